"""The long synthetic walk: its layout (over 100 m, staircases up and down), a scene whose true surface is the
floor the camera walks on, and a short rendered prefix that maps onto its ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from semcli.classes import SemanticClass
from semcli.cli import main
from semcli.config import load_build_map_config
from semcli.pipeline.report import score
from semcli.pipeline.run import run_pipeline
from semcli.pipeline.segment import RecordedSegmenter
from semcli.session.frames import open_source
from semcli.synth.truth import ground_truth_grid
from semcli.synth.walk import (
    MOVES,
    NODE_SPACING,
    ROOM_SIDE,
    SPEED,
    make_walk_scene,
    make_walk_trajectory,
)

RES = 0.05


@pytest.fixture(scope="module")
def walk():
    scene, layout = make_walk_scene(np.random.default_rng(11))
    return scene, layout, make_walk_trajectory(layout), ground_truth_grid(scene, RES)


def _truth_at(grid, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True height and class at map points (nearest grid cell)."""
    col = np.floor((xy[:, 0] - grid.origin_xy[0]) / grid.resolution).astype(int)
    row = np.floor((xy[:, 1] - grid.origin_xy[1]) / grid.resolution).astype(int)
    return grid.height[row, col], grid.classes[row, col]


def test_the_walk_is_long_and_climbs_and_descends(walk) -> None:
    _, layout, trajectory, _ = walk
    kinds = [link.kind for link in layout.links]
    assert kinds.count("up") == 3 and kinds.count("down") == 3
    assert trajectory.length >= 100.0 and trajectory.frames(15.0) >= 2000
    rises = np.diff(layout.levels)
    for link, rise in zip(layout.links, rises, strict=True):
        expected = {"corridor": 0.0, "up": link.steps * link.riser, "down": -link.steps * link.riser}[link.kind]
        assert rise == pytest.approx(expected)
        assert link.kind == "corridor" or 0.14 <= link.riser <= 0.18
    steps = np.diff(layout.centres, axis=0)
    assert np.allclose(np.linalg.norm(steps, axis=1), NODE_SPACING) and len(steps) == len(MOVES)
    assert len({tuple(c) for c in np.round(layout.centres, 6)}) == len(layout.centres)  # no room visited twice


def test_the_camera_walks_1_3_m_above_the_true_floor(walk) -> None:
    _, layout, trajectory, grid = walk
    h, cls = _truth_at(grid, layout.centres)
    np.testing.assert_allclose(h, layout.levels, atol=1e-5)  # every room's floor at its level (float32 rays)
    assert np.all(cls == SemanticClass.GROUND)
    s = np.arange(0.0, trajectory.length, 0.5)
    poses = [trajectory.pose(v / SPEED) for v in s]
    xy = np.array([p.translation[:2] for p in poses])
    floor, under = _truth_at(grid, xy)
    assert np.all(np.isin(under, [SemanticClass.GROUND, SemanticClass.STAIRS]))  # never over a wall or crate
    above = np.array([p.translation[2] for p in poses]) - floor
    flat = np.abs(np.gradient(floor)) < 1e-6  # away from the stairs, where the surface is smoothed into a ramp
    assert flat.mean() > 0.8
    np.testing.assert_allclose(above[flat], trajectory.height, atol=trajectory.bob + 0.01)
    assert np.all(np.abs(above - trajectory.height) < 0.25)
    on_stairs = under == SemanticClass.STAIRS
    assert on_stairs.sum() * 0.5 > 6 * 1.5  # six flights, each walked over for more than 1.5 m
    rooms = np.max(np.abs(xy[:, None, :] - layout.centres[None]), axis=2).min(axis=1) < ROOM_SIDE / 2
    assert rooms.mean() > 0.4  # about half of the path runs through rooms, the rest through links


def test_a_rendered_prefix_maps_onto_its_ground_truth(tmp_path: Path) -> None:
    out = tmp_path / "walk.mcap"
    args = ["synth", "--scene", "walk", "--frames", "12", "--width", "160", "--height", "90", "--out", str(out)]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("sys.argv", ["semcli", *args])
        with pytest.raises(SystemExit) as done:
            main()
    assert done.value.code in (0, None)
    cfg = load_build_map_config(overrides={"map": {"size": [8.0, 6.0], "center": [2.0, 0.0]}})
    with open_source(out) as source:
        assert len(source) == 12
        assert json.loads(source.metadata["synth"]["scene"])["kind"] == "walk"
        result = run_pipeline(source.frames(), cfg, RecordedSegmenter())
        accuracy, _ = score(result, cfg, result.classes(), source.ground_truth_grid, source.metadata)
    assert accuracy is not None and result.frames_mapped == 12
    assert accuracy.floor.cells > 5000 and accuracy.floor.mean_abs_m < 0.003
    assert accuracy.semantic_accuracy > 0.9
