"""Small sessions of a camera above a flat floor, for the sanity-check tests: depth ray-cast analytically with
scipy's rotations (independent of the pipeline's pose code), written in a chosen encoding and unit, with
optional IMU, a chosen map frame for /tf, and per-pixel labels (all ground) for the recorded segmenter."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from semcli.frame import ImuSample
from semcli.geometry import CameraIntrinsics, RigidTransform
from semcli.session import messages as m
from semcli.session import topics
from semcli.session.writer import SessionWriter

K = CameraIntrinsics(80, 60, 60.0, 60.0, 39.5, 29.5)
PERIOD_NS = 100_000_000
T0 = 1_700_000_000_000_000_000
G = 9.81
BODY_OPTICAL = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
"""Columns: the optical x (right), y (down), z (forward) axes in a body frame x forward, y left, z up."""
Y_UP = Rotation.from_euler("x", -90, degrees=True).as_matrix()
"""Takes a z-up world into a y-up map frame (world up becomes map +y), as 3DMatch-style worlds are."""


@dataclass(frozen=True)
class Floor:
    """A camera ``height`` m above a floor, looking along +x, pitched down by ``pitch_deg``."""

    height: float = 0.8
    pitch_deg: float = 40.0

    @property
    def world_body(self) -> np.ndarray:
        return Rotation.from_euler("y", self.pitch_deg, degrees=True).as_matrix()

    def depth(self, k: CameraIntrinsics = K, max_range: float = 6.0) -> np.ndarray:
        """(H, W) depth in metres along the optical axis to the floor z = 0 (0 where a ray misses it or the floor
        lies beyond ``max_range``, as a stereo camera's range ends)."""
        u, v = np.meshgrid(np.arange(k.width) + 0.0, np.arange(k.height) + 0.0)
        rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)
        down = -(rays @ (self.world_body @ BODY_OPTICAL).T)[..., 2]
        depth = np.where(down > 1e-6, self.height / np.maximum(down, 1e-6), 0.0)
        return np.where(depth <= max_range, depth, 0.0)


def write_floor_session(
    path: Path,
    *,
    frames: int = 3,
    floor: Floor = Floor(),
    encoding: str = "16UC1",
    per_metre: float = 1000.0,
    depth: Callable[[int, np.ndarray], np.ndarray] | None = None,
    k: CameraIntrinsics = K,
    info: CameraIntrinsics | None = None,
    imu: bool = False,
    imu_shock: float = 0.0,
    map_from_world: np.ndarray | None = None,
    tf: bool = True,
) -> Path:
    """Write the floor session: depth in metres times ``per_metre`` in ``encoding`` (``depth(i, metres)`` may
    replace frame i's), /tf map -> camera_link with ``map_from_world`` applied (a y-up map: Y_UP); the camera
    infos say ``info`` (default: the true ``k``); ``imu_shock`` (m/s²) is added along the camera's x to the first IMU
    sample (a knock, or a synthetic path's kink at its start)."""
    world_color = floor.world_body @ BODY_OPTICAL
    map_from_world = np.eye(3) if map_from_world is None else map_from_world
    link = RigidTransform(map_from_world @ floor.world_body, map_from_world @ np.array([0.0, 0.0, floor.height]))
    truth = floor.depth(k)
    info = k if info is None else info
    with SessionWriter(path) as w:
        w.write_tf(T0, topics.BASE_FRAME, topics.COLOR_OPTICAL_FRAME, RigidTransform(BODY_OPTICAL), static=True)
        w.write_tf(T0, topics.BASE_FRAME, topics.IMU_OPTICAL_FRAME, RigidTransform(BODY_OPTICAL), static=True)
        for i in range(frames):
            ns = T0 + i * PERIOD_NS
            if imu:
                for j in range(3, -1, -1):  # in time order, the last at the frame's stamp
                    force = world_color.T @ [0.0, 0.0, G] + (imu_shock if i == 0 and j == 3 else 0.0) * np.eye(3)[0]
                    w.write_imu(ImuSample(ns - j * PERIOD_NS // 4, force, np.zeros(3)))
            if tf:
                w.write_tf(ns, topics.MAP_FRAME, topics.BASE_FRAME, link)
            w.write_camera_info(topics.COLOR_INFO, ns, topics.COLOR_OPTICAL_FRAME, info)
            w.write_color(ns, np.full((k.height, k.width, 3), 128, np.uint8))
            w.write_camera_info(topics.ALIGNED_DEPTH_INFO, ns, topics.COLOR_OPTICAL_FRAME, info)
            metres = truth if depth is None else depth(i, truth)
            raw = metres * per_metre
            raw = np.round(raw).astype(np.uint16) if encoding == "16UC1" else raw.astype(np.float32)
            msg = m.image_msg(ns, topics.COLOR_OPTICAL_FRAME, raw, encoding)
            w.write(topics.ALIGNED_DEPTH, m.IMAGE, msg, ns)
            labels = np.ones((k.height, k.width), np.uint8)
            w.write_ground_truth_frame(ns, labels, np.zeros((k.height, k.width), np.uint16))
    return path
