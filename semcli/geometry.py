"""Geometry on the ground floor: the pinhole camera, rigid transforms and rotations, the optical-frame axes, height
steps on a grid.

Conventions: camera frames are optical (x right, y down, z forward); body/link frames are ROS's (x forward,
y left, z up); the map frame is gravity-aligned with z up. A :class:`RigidTransform` ``T_a_b`` maps points
from frame b into frame a: ``p_a = R p_b + t``. Every rotation conversion goes through scipy's ``Rotation``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""Rotation taking optical-frame vectors (x right, y down, z forward) into a body frame (x fwd, y left, z up)."""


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

    @staticmethod
    def from_hfov(width: int, height: int, hfov_deg: float) -> CameraIntrinsics:
        """Square pixels with the given horizontal field of view and the principal point at the image centre,
        ((w − 1)/2, (h − 1)/2) in the pixel-centre convention used throughout (pixel u spans [u − ½, u + ½])."""
        f = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        return CameraIntrinsics(width, height, float(f), float(f), (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def pinhole(self) -> np.ndarray:
        """(fx, fy, cx, cy) as float64, the form the numba kernels take a camera in."""
        return np.array([self.fx, self.fy, self.cx, self.cy], np.float64)

    def ray_x(self, u: np.ndarray) -> np.ndarray:
        """x/z of the ray through pixel column(s) ``u``: back-projection X = (u − cx)·Z/fx is ray_x(u)·Z."""
        return (np.asarray(u, np.float64) - self.cx) / self.fx

    def ray_y(self, v: np.ndarray) -> np.ndarray:
        """y/z of the ray through pixel row(s) ``v``: Y = (v − cy)·Z/fy is ray_y(v)·Z."""
        return (np.asarray(v, np.float64) - self.cy) / self.fy

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 3) rays (x/z, y/z, 1) through every pixel centre, row-major as the image."""
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        return np.stack([self.ray_x(u), self.ray_y(v), np.ones_like(u)], axis=-1)

    def back_project(self, depth: np.ndarray) -> np.ndarray:
        """(H, W, 3) points of a depth image (metres along the optical axis) in the camera's optical frame."""
        return self.pixel_rays() * np.asarray(depth, np.float64)[..., None]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (u, v) of optical-frame points (..., 3) with z > 0: u = fx·x/z + cx, v = fy·y/z + cy."""
        p = np.asarray(points, np.float64)
        return project_point(self.fx, self.fy, self.cx, self.cy, p[..., 0], p[..., 1], p[..., 2])


def project_point(fx: float, fy: float, cx: float, cy: float, x: float, y: float, z: float) -> tuple[float, float]:
    """The pinhole projection u = fx·x/z + cx, v = fy·y/z + cy (plain arithmetic, so numba kernels compile it)."""
    return fx * x / z + cx, fy * y / z + cy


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

    @property
    def up(self) -> np.ndarray:
        """The parent frame's +z (against gravity in a gravity-aligned map) in the child frame: the rotation's third
        row, e.g. which way is up in a camera's optical frame given T_map_camera."""
        return np.asarray(self.rotation, float)[2].copy()


def quaternion_from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix, w ≥ 0 (ROS's order)."""
    return Rotation.from_matrix(np.asarray(r, float)).as_quat(canonical=True)


def matrix_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w), normalised first; a zero or non-finite one is a ValueError."""
    q = np.asarray(q, float)
    if not (np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.0):
        raise ValueError(f"not a rotation quaternion: {q.tolist()}")
    return Rotation.from_quat(q).as_matrix()


def rotation_zyx(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll) (intrinsic z-y'-x''); on a body frame positive pitch tilts x down."""
    return Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()


def rotation_vector(r: np.ndarray) -> np.ndarray:
    """Axis·angle (rad) of a rotation matrix: the SO(3) logarithm."""
    return Rotation.from_matrix(np.asarray(r, float)).as_rotvec()


def unit_vector(v: np.ndarray | None) -> np.ndarray | None:
    """``v`` scaled to length 1 (float64); None for None or a zero or non-finite vector (no direction)."""
    if v is None:
        return None
    v = np.asarray(v, np.float64)
    norm = np.linalg.norm(v)
    return v / norm if np.isfinite(v).all() and norm > 0 else None


def discontinuities(height: np.ndarray, jump: float, where: np.ndarray | None = None) -> np.ndarray:
    """Cells (of a map, or pixels) with a 4-neighbour whose height differs by more than ``jump`` (both cells in
    ``where`` if given); NaN heights never differ."""
    out = np.zeros(height.shape, bool)
    ok = np.ones(height.shape, bool) if where is None else where
    for axis in (0, 1):
        a = [slice(None), slice(None)]
        b = [slice(None), slice(None)]
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        ta, tb = tuple(a), tuple(b)
        with np.errstate(invalid="ignore"):
            step = (np.abs(height[ta] - height[tb]) > jump) & ok[ta] & ok[tb]
        out[ta] |= step
        out[tb] |= step
    return out
