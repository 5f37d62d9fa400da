"""The README's static pose for the shared D435 bag levels its two walls (the camera looks at a wall corner).

The walls are fitted here by trimmed least squares on two image regions (the far wall on the left, the near
side wall on the right), independent of build-map's own plane check; with the README's pitch and roll their
normals must be horizontal in the map frame (scipy builds the rotation from the documented convention).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from source_fixtures import readme_bag_pose

from semcli.session.frames import open_source

BODY_OPTICAL = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def _wall_normal(points: np.ndarray) -> np.ndarray:
    """Unit normal of the plane through most of ``points``: SVD refits on the points ever nearer the last plane."""
    q = points
    for tol in (0.05, 0.02, 0.01, 0.01):
        c = q.mean(axis=0)
        n = np.linalg.svd(q - c, full_matrices=False)[2][2]
        q = points[np.abs((points - c) @ n) < tol]
    assert len(q) > 0.2 * len(points)
    return n


def test_the_readme_static_pose_levels_the_bag_s_walls(realsense_bag: Path, repo_root: Path) -> None:
    pose = readme_bag_pose(repo_root)
    assert set(pose) == {"height", "pitch_deg", "roll_deg"}
    with open_source(realsense_bag) as source:
        frame = next(iter(source.frames()))
    depth = frame.depth
    points = frame.depth_intrinsics.back_project(depth)
    u = np.arange(depth.shape[1])[None, :]
    far = (depth > 1.6) & (depth < 2.1) & (u < 320)
    near = (depth > 0.2) & (depth < 1.2) & (u > 420)
    walls = [frame.depth_to_color.rotation @ _wall_normal(points[mask]) for mask in (far, near)]
    assert math.degrees(math.acos(abs(float(walls[0] @ walls[1])))) > 80  # two walls, not one

    def tilts(pitch_deg: float, roll_deg: float) -> list[float]:
        body = Rotation.from_euler("YX", [pitch_deg, roll_deg], degrees=True).as_matrix()  # Ry(pitch)·Rx(roll)
        return [math.degrees(math.asin(abs(float((body @ BODY_OPTICAL @ n)[2])))) for n in walls]

    assert max(tilts(pose["pitch_deg"], pose["roll_deg"])) < 1.0
    assert max(tilts(30.0, 0.0)) > 25.0  # the earlier example's 30° down does not fit this recording
