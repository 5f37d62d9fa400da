"""The frame contract between recordings (semcli.session) and the mapping pipeline: one time-synchronised
RGB-D frame, its IMU samples and, in synthetic sessions, its ground truth. Geometry types: semcli.geometry.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from semcli.geometry import CameraIntrinsics, RigidTransform

GRAVITY = 9.80665
"""Standard gravity (m/s²): the specific force an IMU at rest measures."""


@dataclass(frozen=True)
class ImuSample:
    """One IMU reading in the IMU frame: specific force (m/s², +g up when at rest) and angular rate (rad/s)."""

    stamp_ns: int
    linear_acceleration: np.ndarray
    angular_velocity: np.ndarray


@dataclass(frozen=True)
class FrameGroundTruth:
    """Per-frame labels of a synthetic session, aligned to the color image."""

    class_image: np.ndarray
    """(H, W) uint8 :class:`semcli.classes.SemanticClass` ids (0 background)."""
    instance_image: np.ndarray
    """(H, W) uint16 instance ids, 0 = none."""


@dataclass(frozen=True)
class GridGroundTruth:
    """The true map of a synthetic scene, cell (row i, col j) centred at origin + ((j+.5)·res, (i+.5)·res)."""

    height: np.ndarray
    """(rows, cols) float32 terrain height in the map frame (nan where nothing)."""
    classes: np.ndarray
    """(rows, cols) uint8 class ids of the top surface."""
    resolution: float
    origin_xy: tuple[float, float]


@dataclass
class Frame:
    """One synchronised RGB-D frame as the source stage yields it."""

    index: int
    stamp_ns: int
    depth: np.ndarray
    """(H, W) float32 depth in metres along the optical axis; 0 where invalid."""
    depth_intrinsics: CameraIntrinsics
    color: np.ndarray | None
    """(H, W, 3) uint8 RGB, or None for depth-only recordings."""
    color_intrinsics: CameraIntrinsics
    depth_to_color: RigidTransform
    """Extrinsics from the depth optical frame to the color optical frame (identity when aligned)."""
    aligned: bool
    """True when depth is already registered to the color image (same size and intrinsics)."""
    pose: RigidTransform | None = None
    """T_map_color: the color optical frame in the gravity-aligned map frame, when known."""
    imu: list[ImuSample] = field(default_factory=list)
    """IMU samples since the previous frame, in the color optical frame."""
    ground_truth: FrameGroundTruth | None = None
