"""Run-level checks of a build-map run: was anything mapped, is the map frame's z up, are the heights plausible.

- Frames whose depth gave no height measurement are counted by cause (all-zero depth, or no pixel within the
  cloud depth range); a run in which no cell received a point is an InputError with the cause.
- Gravity: with IMU samples (and a pose source other than ``imu``, which is gravity by construction), the
  mean specific force of the first GRAVITY_FRAMES frames' samples (shocks outside SHOCK_BAND left out) rotated
  into the map frame must point along +z. Without
  IMU, the dominant planes of the first frame with enough points are fitted (RANSAC) in the map frame: a plane
  whose normal is near the camera's image-up direction is taken as floor and must be level, any other as floor
  or wall, whichever it is nearer to. The largest deviation over tolerance is a warning with the angle.
- Heights: more than HEIGHT_OUTLIER_SHARE of the observed cells outside ``checks.height_range`` is a warning.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np

from semcli import notices
from semcli.config import BuildMapConfig
from semcli.errors import InputError
from semcli.frame import GRAVITY, Frame
from semcli.geometry import RigidTransform
from semcli.pipeline.grid import ElevationMap
from semcli.pipeline.height import HeightMeasurements

EMPTY_ALL_ZERO = "all-zero depth"
EMPTY_NO_POINTS = "no depth within the cloud range"
GRAVITY_FRAMES = 30
"""Frames whose IMU samples are averaged for the gravity check (walking accelerations average out)."""
SHOCK_BAND = (0.5 * GRAVITY, 1.5 * GRAVITY)
"""Specific-force magnitudes (m/s²) the gravity check averages: a sample outside (a knock, a footfall's shock,
a synthetic path's kink) would outweigh many good ones, so it is left out."""
PLANE_MIN_POINTS = 500
PLANE_SAMPLE = 4000
PLANE_TOLERANCE_M = 0.02
PLANE_MIN_SHARE = 0.15
"""Planes fitted for the gravity check: inlier distance, and the least share of the points a plane must hold."""
PLANE_ITERATIONS = 200
FLOOR_CONE_DEG = 45.0
"""A plane whose normal lies within this angle of the camera's image-up direction is taken as floor."""
HEIGHT_OUTLIER_SHARE = 0.01


def dominant_planes(points: np.ndarray, seed: int = 0) -> list[tuple[np.ndarray, float]]:
    """(unit normal, share of the points) of up to three planes holding at least PLANE_MIN_SHARE of ``points``
    (N, 3) each, largest first: RANSAC on a subsample, each normal refined by SVD of its inliers."""
    rng = np.random.default_rng(seed)
    pts = np.asarray(points, np.float64)
    if len(pts) > PLANE_SAMPLE:
        pts = pts[rng.choice(len(pts), PLANE_SAMPLE, replace=False)]
    total, planes = len(pts), []
    while len(planes) < 3 and len(pts) >= max(3, PLANE_MIN_SHARE * total):
        tri = pts[rng.integers(0, len(pts), (PLANE_ITERATIONS, 3))]
        normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(normals, axis=1)
        ok = norm > 1e-9
        if not ok.any():
            break
        normals, tri = normals[ok] / norm[ok, None], tri[ok]
        dist = np.abs(pts @ normals.T - np.einsum("ij,ij->i", tri[:, 0], normals))  # (points, candidates)
        inliers = dist[:, np.argmax((dist < PLANE_TOLERANCE_M).sum(axis=0))] < PLANE_TOLERANCE_M
        if inliers.sum() < PLANE_MIN_SHARE * total:
            break
        q = pts[inliers]
        normal = np.linalg.svd(q - q.mean(axis=0), full_matrices=False)[2][2]
        planes.append((normal, float(inliers.sum() / total)))
        pts = pts[~inliers]
    return planes


def plane_tilt_deg(normal: np.ndarray, camera_up: np.ndarray) -> float:
    """How far (degrees) a plane is from level, if it faces the camera's up direction (a floor), else from
    level or vertical, whichever is nearer (a wall, or a floor seen steeply from above)."""
    from_level = math.degrees(math.acos(min(1.0, abs(float(normal[2])))))
    if abs(float(np.dot(normal, camera_up))) >= math.cos(math.radians(FLOOR_CONE_DEG)):
        return from_level
    return min(from_level, 90.0 - from_level)


class RunChecks:
    """Collects what the checks need frame by frame (:meth:`frame`) and judges the run (:meth:`finish`)."""

    def __init__(self, cfg: BuildMapConfig, session: str, *, gravity: bool = True) -> None:
        self.cfg = cfg
        self.session = session
        self.gravity = gravity
        """False: no gravity evidence is gathered (a merge checks each of its sessions' frames on their own)."""
        self.empty: Counter[str] = Counter()
        self._force = np.zeros(3)
        self._imu_frames = 0
        self._plane_tilt: float | None = None
        self._empty_median_m: float | None = None
        """Median valid depth of the first frame that gave no point though it had depth (a unit hint)."""

    def frame(self, frame: Frame, pose: RigidTransform, meas: HeightMeasurements) -> None:
        """Take one mapped frame: count it if it gave no point, gather gravity evidence from the first frames."""
        if len(meas) == 0:
            valid = frame.depth[frame.depth > 0]
            self.empty[EMPTY_NO_POINTS if valid.size else EMPTY_ALL_ZERO] += 1
            if valid.size and self._empty_median_m is None:
                self._empty_median_m = float(np.median(valid))
        if not self.gravity:
            return
        rotation = np.asarray(pose.rotation, np.float64)
        if frame.imu and self._imu_frames < GRAVITY_FRAMES and self.cfg.pose.source != "imu":
            self._imu_frames += 1
            forces = np.array([s.linear_acceleration for s in frame.imu], np.float64)
            magnitude = np.linalg.norm(forces, axis=1)
            usable = forces[(magnitude >= SHOCK_BAND[0]) & (magnitude <= SHOCK_BAND[1])]
            self._force += rotation @ usable.sum(axis=0)
        if self._plane_tilt is None and len(meas) >= PLANE_MIN_POINTS:
            points = np.column_stack([meas.x, meas.y, meas.height])
            camera_up = rotation @ np.array([0.0, -1.0, 0.0])  # the optical frame's image-up direction
            tilts = [plane_tilt_deg(n, camera_up) for n, _ in dominant_planes(points)]
            self._plane_tilt = max(tilts, default=0.0)

    def gravity_angle(self) -> tuple[str, float] | None:
        """(what measured it, angle in degrees between the measured up direction and the map's +z)."""
        norm = float(np.linalg.norm(self._force))
        if self._imu_frames and norm > 0:
            return "IMU", math.degrees(math.acos(max(-1.0, min(1.0, self._force[2] / norm))))
        if self._plane_tilt is not None and self.cfg.pose.source != "imu":
            return "dominant planes", self._plane_tilt
        return None

    def check_gravity(self) -> tuple[str, float] | None:
        """:meth:`gravity_angle`, with a warning when it exceeds ``checks.gravity_tolerance_deg``."""
        gravity = self.gravity_angle()
        if gravity is not None and gravity[1] > self.cfg.checks.gravity_tolerance_deg:
            self._warn_tilt(*gravity)
        return gravity

    def finish(self, emap: ElevationMap, frames_processed: int, points: int) -> dict[str, Any]:
        """Judge the run: an InputError when no cell received a point, warnings for empty frames, a tilted map
        frame and implausible heights. Returns what report.json records of the checks."""
        observed = emap.count > 0
        if not observed.any():
            why = self._why_empty(points)
            raise InputError(f"{self.session}: nothing was mapped: no cell received a point ({why})")
        if self.empty:
            causes = ", ".join(f"{n} {cause}" for cause, n in self.empty.items())
            notices.warn(
                "frames-without-points",
                f"{self.session}: {sum(self.empty.values())} of {frames_processed} frames gave no point ({causes})",
            )
        gravity = self.check_gravity()
        lo, hi = self.cfg.checks.height_range
        h = emap.height[observed]
        outside = float(np.mean((h < lo) | (h > hi)))
        if outside > HEIGHT_OUTLIER_SHARE:
            notices.warn(
                "implausible-heights",
                f"{self.session}: {100 * outside:.1f}% of the mapped cells lie outside the plausible heights "
                f"{lo:g}…{hi:g} m (checks.height_range; heights {float(h.min()):.2f}…{float(h.max()):.2f} m): "
                "check pose.height and the pose source",
            )
        return {
            "frames_without_points": dict(self.empty),
            "gravity": None if gravity is None else {"from": gravity[0], "angle_deg": gravity[1]},
            "height_outside_share": outside,
        }

    def _why_empty(self, points: int) -> str:
        n = sum(self.empty.values())
        if points > 0:
            return f"its {points} points all fell outside the map: check map.size and map.center"
        if self.empty.keys() == {EMPTY_ALL_ZERO}:
            return f"the depth of all {n} frames is zero"
        c = self.cfg.cloud
        depth_range = f"cloud.min_depth…max_depth, {c.min_depth:g}…{c.max_depth:g} m"
        median = "" if self._empty_median_m is None else f"; median depth {self._empty_median_m:.3g} m: check its unit"
        return f"no depth pixel of its {n} frames lies within {depth_range}{median}"

    def _warn_tilt(self, source: str, angle: float) -> None:
        pose = self.cfg.pose
        if pose.source == "static":
            hint = "check pose.pitch_deg and pose.roll_deg" + (" or use --pose imu" if source == "IMU" else "")
        else:
            hint = "the map frame of /tf is not z-up" + (": use --pose imu" if source == "IMU" else "")
        notices.warn(
            "map-not-gravity-aligned",
            f"{self.session}: the map frame's z axis is {angle:.1f}° from the up direction measured by the "
            f"{source} (tolerance {self.cfg.checks.gravity_tolerance_deg:g}°): {hint}",
        )
