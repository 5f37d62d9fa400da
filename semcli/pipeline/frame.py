"""The data that flows into the pipeline: one time-synchronised RGB-D frame and its camera geometry.

Conventions: camera frames are optical (x right, y down, z forward); the map frame is gravity-aligned
with z up. A :class:`RigidTransform` ``T_a_b`` maps points from frame b into frame a: ``p_a = R p_b + t``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of one stream (plumb-bob distortion coefficients kept for the record)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: str = "plumb_bob"
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class RigidTransform:
    """A rotation + translation; ``apply`` maps points from the child frame into the parent frame."""

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @staticmethod
    def identity() -> RigidTransform:
        """The transform that changes nothing."""
        return RigidTransform(np.eye(3), np.zeros(3))

    @staticmethod
    def from_matrix(m: np.ndarray) -> RigidTransform:
        """From a 4x4 (or 3x4) homogeneous matrix."""
        return RigidTransform(np.asarray(m[:3, :3], float), np.asarray(m[:3, 3], float))

    @property
    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous matrix."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation
        return m

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform (N, 3) points."""
        return points @ self.rotation.T + self.translation

    def compose(self, other: RigidTransform) -> RigidTransform:
        """``self * other``: first ``other``, then ``self``."""
        return RigidTransform(self.rotation @ other.rotation, self.rotation @ other.translation + self.translation)

    def inverse(self) -> RigidTransform:
        """T_b_a of T_a_b (R^T, -R^T t)."""
        rt = self.rotation.T
        return RigidTransform(rt, -rt @ self.translation)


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
