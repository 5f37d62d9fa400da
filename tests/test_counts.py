"""Honest counts: frames mapped are the frames that put points into cells, and every depth pixel read is either
fused or counted as dropped by reason (a synthetic walk mapped into a box too small for it)."""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from map_scenes import StepScene
from synth_sessions import small_session

from semcli.classes import SemanticClass
from semcli.config import load_build_map_config
from semcli.frame import Frame
from semcli.geometry import CameraIntrinsics, RigidTransform
from semcli.pipeline.height import HeightMeasurements
from semcli.pipeline.report import build_report, summary_table
from semcli.pipeline.run import (
    DROP_DEPTH,
    DROP_NO_POSE,
    DROP_OUTSIDE,
    DROP_SKIPPED,
    SKIP_BAD_POSE,
    RunResult,
    run_pipeline,
)
from semcli.pipeline.segment import RecordedSegmenter
from semcli.session.frames import open_source

FRAMES = 6
RES = 0.05
SMALL_BOX = {"size": [1.5, 1.5], "resolution": RES, "center": [1.0, 0.0]}
"""x 0.25..1.75 m: the walk starts at x = 0.5 looking along +x and ends about 2 m further, past the box."""
BIG_BOX = {"size": [12.0, 12.0], "resolution": RES, "center": [1.0, 0.0]}
"""Holds everything the camera sees within 3.5 m, on the same cell lattice as SMALL_BOX."""


@pytest.fixture(scope="module")
def walk(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return small_session(tmp_path_factory.mktemp("walk"), "walk", seed=5, frames=FRAMES)


def _run(
    session: Path,
    box: dict[str, object],
    max_frames: int | None = None,
    dynamic: tuple[str, ...] = (),
    on_frame: Callable[[Frame, RigidTransform, HeightMeasurements], None] | None = None,
    person_rules: bool = True,
) -> RunResult:
    """Map with recorded labels, no Mahalanobis gate, one height cluster per cell, no visibility clean-up and no
    dynamic classes (so every point that reaches a cell adds to its count) and no mixed-pixel filter (so the pixels
    dropped for their depth are exactly those outside the depth range); ``person_rules`` False: the dynamic classes
    vote by their shares and decay like the others (no dynamic_top_margin, dynamic_decay = class_decay)."""
    fusion = {"mahalanobis_threshold": float("inf"), "cluster_gate": float("inf"), "visibility_rays": 0}
    if not person_rules:
        fusion |= {"dynamic_top_margin": None, "dynamic_decay": load_build_map_config().fusion.class_decay}
    overrides = {"map": box, "fusion": {**fusion, "dynamic_classes": list(dynamic)}, "frames": {"max": max_frames}}
    overrides["cloud"] = {"min_incidence_deg": 0.0}
    cfg = load_build_map_config(overrides=overrides)
    with open_source(session) as source:
        frames = list(source.frames())
    return run_pipeline(frames, cfg, RecordedSegmenter(), on_frame=on_frame)


def _inside(big: RunResult, small: RunResult) -> np.ndarray:
    """The big map's cells that the small map covers (both grids share the cell lattice)."""
    gb, gs = big.emap.geometry, small.emap.geometry
    c0, r0 = (round((s - b) / RES) for s, b in zip(gs.origin_xy, gb.origin_xy, strict=True))
    return big.emap.count[r0 : r0 + gs.rows, c0 : c0 + gs.cols]


def test_a_walk_out_of_the_box_counts_what_it_drops(walk: Path) -> None:
    big, small = _run(walk, BIG_BOX), _run(walk, SMALL_BOX)
    with open_source(walk) as source:
        depths = [f.depth for f in source.frames()]
    pixels = sum(d.size for d in depths)
    in_range = sum(int(np.count_nonzero((d >= 0.3) & (d <= 3.5))) for d in depths)
    for r in (big, small):
        assert r.frames_read == FRAMES and r.dropped[DROP_DEPTH] == pixels - in_range
        assert r.points + sum(r.dropped.values()) == pixels
        assert r.points == int(r.emap.count.sum())  # no gate: every point that reached a cell counts there
    assert big.dropped[DROP_OUTSIDE] == 0 and big.points == in_range
    # the same points, fewer of them inside: the small map holds exactly the big map's points in its cells
    assert small.points == int(_inside(big, small).sum()) > 0
    assert small.dropped[DROP_OUTSIDE] == big.points - small.points > 0.3 * big.points
    # a frame is mapped when the big map's run of it alone puts points into the small box's cells
    seen = [int(_inside(_run(walk, BIG_BOX, k + 1), small).sum()) for k in range(FRAMES)]
    contributing = int(np.count_nonzero(np.diff([0, *seen])))
    assert small.frames_mapped == contributing < FRAMES == len(small.durations_ns)
    assert big.frames_mapped == FRAMES


def test_points_of_dynamic_classes_reach_cells_but_add_no_height(walk: Path) -> None:
    """With person dynamic the same points reach the big map's cells (and are fused), and its count layer holds all
    of them but the person-labelled ones, which cast their class votes only: without the person rules the very votes
    of the static run, with them (the default) other votes only in cells the person's evidence reached."""
    person: list[int] = []

    def count_person(frame: Frame, pose: RigidTransform, meas: HeightMeasurements) -> None:
        person.append(int(np.count_nonzero(meas.labels == SemanticClass.PERSON)))

    big, dynamic = _run(walk, BIG_BOX), _run(walk, BIG_BOX, dynamic=("person",), on_frame=count_person)
    assert dynamic.points == big.points == int(big.emap.count.sum()) and sum(person) > 0
    assert int(dynamic.emap.count.sum()) == big.points - sum(person)
    plain = _run(walk, BIG_BOX, dynamic=("person",), person_rules=False)
    np.testing.assert_allclose(plain.emap.class_evidence, big.emap.class_evidence)
    changed = (dynamic.emap.class_evidence != big.emap.class_evidence).any(axis=2)
    assert changed.any() and not changed[big.emap.class_evidence[..., SemanticClass.PERSON] == 0].any()


def test_the_report_and_table_carry_the_counts(walk: Path) -> None:
    small = _run(walk, SMALL_BOX)
    cfg = load_build_map_config(overrides={"map": SMALL_BOX})
    inputs = {"frames_in_session": FRAMES}
    timing = {"frames": FRAMES, "total": {}, "rate_hz": 1.0}
    report = build_report(inputs, cfg, small, small.emap.classes(0.8), None, timing)
    fr, pts = report["frames"], report["points"]
    assert (fr["read"], fr["processed"], fr["mapped"]) == (FRAMES, FRAMES, small.frames_mapped)
    assert pts["fused"] == small.points and pts["read"] == FRAMES * 160 * 90
    assert pts["dropped"][DROP_OUTSIDE] == small.dropped[DROP_OUTSIDE]
    from rich.console import Console

    console = Console(width=200, record=True)
    console.print(summary_table(report))
    text = console.export_text()
    empty = FRAMES - small.frames_mapped
    assert f"{small.frames_mapped} of {FRAMES} read, {empty} put no point in the map" in text
    share = 100 * small.dropped[DROP_OUTSIDE] / pts["read"]
    assert re.search(rf"dropped: outside map +│ {small.dropped[DROP_OUTSIDE]:,} \({share:.1f}%\)", text)


def test_frames_without_a_usable_pose_count_their_points_as_dropped() -> None:
    """A nan pose is skipped like a missing one; its valid depth pixels are dropped for the pose, not fused."""
    k = CameraIntrinsics(width=64, height=48, fx=40.0, fy=40.0, cx=31.5, cy=23.5)
    scene = StepScene(camera_height=1.0, pitch=np.radians(40.0), step_x=2.0, step_height=0.15)
    frame = scene.frame(k)
    bad = RigidTransform(np.full((3, 3), np.nan), np.zeros(3))
    frames = [replace(frame, index=i, pose=p) for i, p in enumerate([scene.pose(), bad, None, scene.pose()])]
    frames[3] = replace(frames[3], ground_truth=None)
    cfg = load_build_map_config(overrides={"map": {"size": [8.0, 8.0], "resolution": 0.1, "center": [2.0, 0.0]}})
    result = run_pipeline(frames, cfg, RecordedSegmenter())
    valid = int(np.count_nonzero((frame.depth >= 0.3) & (frame.depth <= 3.5)))
    assert result.skipped == {SKIP_BAD_POSE: 1, "no pose on /tf": 1, "no recorded labels": 1}
    assert result.frames_mapped == 1 and result.points == valid
    assert result.dropped == {
        DROP_DEPTH: 4 * (frame.depth.size - valid),
        DROP_OUTSIDE: 0,
        DROP_NO_POSE: 2 * valid,
        DROP_SKIPPED: valid,
    }
