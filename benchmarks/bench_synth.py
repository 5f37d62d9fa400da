"""Synthetic D455 rendering speed: one 848x480 capture of the default stairs scene (primary rays, two stereo
visibility tests, shadow rays, textures, depth noise) and the scene's ground-truth grid at 5 cm."""

from __future__ import annotations

import numpy as np

from semcli.synth.camera import d455_intrinsics, make_trajectory
from semcli.synth.noise import DepthNoise
from semcli.synth.render import Raycaster
from semcli.synth.scene import make_scene
from semcli.synth.sensor import capture
from semcli.synth.truth import ground_truth_grid

SCENE = make_scene(np.random.default_rng(0), "stairs")
TRAJECTORY = make_trajectory(np.random.default_rng(1), SCENE.stairs, 6.0, "handheld")
K = d455_intrinsics()


def _capture_848() -> float:
    cap = capture(
        Raycaster(SCENE.mesh_at(2.0)), SCENE, TRAJECTORY.pose(2.0), K, DepthNoise(), 0, np.random.default_rng(2)
    )
    return float((cap.depth > 0).mean())


def test_bench_capture_848x480(benchmark) -> None:
    assert benchmark.pedantic(_capture_848, rounds=3, iterations=1, warmup_rounds=1) > 0.5


def test_bench_ground_truth_grid(benchmark) -> None:
    grid = benchmark.pedantic(ground_truth_grid, args=(SCENE, 0.05), rounds=3, iterations=1)
    assert np.isfinite(grid.height).mean() > 0.9  # the room; the margin beyond the walls is nan
