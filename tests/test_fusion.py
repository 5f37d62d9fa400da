"""Kalman height fusion and semantic evidence: hand-computed updates, exact analytic maps, the 80% rule, decay."""

from __future__ import annotations

import math

import numpy as np
import pytest
from map_scenes import DenseView, StepScene, assert_exact_step_map, numpy_clear_seen_through, numpy_fuse

from semcli.classes import UNOBSERVED, SemanticClass
from semcli.config import FusionConfig, InpaintConfig, SensorConfig
from semcli.pipeline.cloud import semantic_cloud
from semcli.pipeline.fusion import GAUGE_SAMPLES, add_map_offset_variance, fuse, refit_map_offset
from semcli.pipeline.grid import GridGeometry
from semcli.pipeline.height import HeightMeasurements, compute_heights
from semcli.pipeline.inpaint import inpaint_holes
from semcli.pipeline.workspace import Workspace

NO_CLAMP = FusionConfig(min_variance=1e-12, max_variance=1.0, mahalanobis_threshold=math.inf)


def _one_cell() -> DenseView:
    return DenseView(GridGeometry(rows=1, cols=1, resolution=0.1, origin_xy=(0.0, 0.0)))


def _at_cell(heights: list[float], variances: list[float], labels: list[int] | None = None) -> HeightMeasurements:
    n = len(heights)
    lab = [SemanticClass.GROUND] * n if labels is None else labels
    return HeightMeasurements(
        np.full(n, 0.05, np.float32),
        np.full(n, 0.05, np.float32),
        np.array(heights, np.float32),
        np.array(variances, np.float32),
        np.array(lab, np.uint8),
    )


def test_kalman_matches_sequential_scalar_updates() -> None:
    frames = [([0.10, 0.12, 0.11], [4e-4, 1e-4, 9e-4]), ([0.13, 0.09], [2.5e-4, 1e-4]), ([0.115], [1e-5])]
    emap = _one_cell()
    for h, v in frames:
        fuse(emap.tiles, _at_cell(h, v), NO_CLAMP)
    # by hand: frame 1 from its first point on, then the cell prior N(mean, 0.01), then every later point
    est, var = float(np.float32(frames[0][0][0])), float(np.float32(frames[0][1][0]))
    for i, (h, v) in enumerate(frames):
        for j, (p, s2) in enumerate(zip(np.float32(h), np.float32(v), strict=True)):
            if i == 0 and j == 0:
                continue
            est, var = (s2 * est + var * p) / (s2 + var), var * s2 / (var + s2)
        if i == 0:
            var = 0.01 * var / (0.01 + var)
    assert emap.height[0, 0] == pytest.approx(est, rel=1e-6)
    assert emap.variance[0, 0] == pytest.approx(var, rel=1e-5)
    assert emap.count[0, 0] == 6


def test_variance_clamps() -> None:
    params = FusionConfig(min_variance=1e-4, max_variance=4e-3, mahalanobis_threshold=math.inf)
    emap = _one_cell()
    fuse(emap.tiles, _at_cell([0.0], [1.0]), params)  # 0.01 * 1 / 1.01 > max
    assert emap.variance[0, 0] == pytest.approx(4e-3)
    for _ in range(5):
        fuse(emap.tiles, _at_cell([0.0] * 10, [1e-4] * 10), params)
    assert emap.variance[0, 0] == pytest.approx(1e-4)


def test_mahalanobis_gate_inflate_rejects_a_single_outlier_frame_and_accepts_a_lasting_change() -> None:
    params = FusionConfig(multi_height_noise=0.003, max_variance=0.01, mahalanobis_threshold=2.5)
    emap = _one_cell()
    for _ in range(3):
        fuse(emap.tiles, _at_cell([0.0] * 20, [1e-4] * 20), params)
    settled = float(emap.variance[0, 0])
    fuse(emap.tiles, _at_cell([0.5] * 20, [1e-4] * 20), params)  # 0.5 m off: gated
    assert emap.height[0, 0] == pytest.approx(0.0, abs=1e-7)
    assert emap.variance[0, 0] == pytest.approx(settled + 0.003, rel=1e-5)
    fuse(emap.tiles, _at_cell([0.0] * 20, [1e-4] * 20), params)  # back to the floor: fused with the inflated prior
    assert abs(emap.height[0, 0]) < 1e-6
    assert emap.variance[0, 0] < 1e-5
    # a person (1.7 m) arrives for good: gated while the variance grows, re-initialised once it is at the max
    heights = []
    for _ in range(6):
        fuse(emap.tiles, _at_cell([1.7] * 20, [1e-4] * 20), params)
        heights.append(float(emap.height[0, 0]))
    assert heights[:4] == pytest.approx([0.0] * 4, abs=1e-6)  # variance 0.003, 0.006, 0.009, 0.01
    assert heights[4:] == pytest.approx([1.7, 1.7], abs=1e-6)


def test_keep_higher_policy() -> None:
    params = FusionConfig(outlier_policy="keep_higher")
    emap = _one_cell()
    fuse(emap.tiles, _at_cell([0.2] * 5, [1e-4] * 5), params)
    fuse(emap.tiles, _at_cell([0.0] * 5, [1e-4] * 5), params)  # lower surface: dropped
    assert emap.height[0, 0] == pytest.approx(0.2)
    fuse(emap.tiles, _at_cell([0.5] * 5, [1e-4] * 5), params)  # higher: replaces
    assert emap.height[0, 0] == pytest.approx(0.5)
    assert emap.variance[0, 0] == pytest.approx(0.01 * 2e-5 / (0.01 + 2e-5), rel=1e-5)


def _fused_row(cells: dict[int, list[SemanticClass]]) -> DenseView:
    """A 1x4 map of 1 m cells after one frame whose points in cell c carry the labels cells[c] (one point each)."""
    emap = DenseView(GridGeometry(rows=1, cols=4, resolution=1.0, origin_xy=(0.0, 0.0)))
    x = np.concatenate([np.full(len(v), c + 0.5) for c, v in cells.items()]).astype(np.float32)
    labels = np.concatenate([np.array(v, np.uint8) for v in cells.values()])
    n = len(x)
    meas = HeightMeasurements(
        x, np.full(n, 0.5, np.float32), np.zeros(n, np.float32), np.full(n, 1e-4, np.float32), labels
    )
    fuse(emap.tiles, meas, FusionConfig())
    return emap


def test_dominance_rule_through_fusion() -> None:
    g, p, b = SemanticClass.GROUND, SemanticClass.PERSON, SemanticClass.BACKGROUND
    emap = _fused_row({0: [g] * 9 + [p], 1: [g] * 8 + [p] * 2, 2: [b] * 9 + [g]})  # 90 %, exactly 80 %, background
    assert emap.classes(0.8).tolist() == [[g, SemanticClass.OBSTACLE, SemanticClass.OBSTACLE, UNOBSERVED]]
    assert emap.classes(0.75).tolist()[0][1] == g


def test_a_person_above_the_floor_claims_the_cell() -> None:
    """8 floor points and 2 of a person's arm 1.2 m above them in one cell: the person's alone vote (evidence 1.0,
    the cell person), with dynamic_top_margin None the shares (0.8 / 0.2: obstacle under the 80% rule). A foot within
    the margin of the floor and a person under a higher static surface (a table) do not claim, and a person's points
    above a wall's (background) take no vote from the wall: the shares vote."""
    g, p, b = SemanticClass.GROUND, SemanticClass.PERSON, SemanticClass.BACKGROUND

    def fused(heights: list[float], labels: list[int], margin: float | None = 0.1) -> DenseView:
        emap = _one_cell()
        fuse(emap.tiles, _at_cell(heights, [1e-4] * len(heights), labels), FusionConfig(dynamic_top_margin=margin))
        return emap

    def evidence(heights: list[float], labels: list[int], margin: float | None = 0.1) -> np.ndarray:
        return fused(heights, labels, margin).class_evidence[0, 0, [g, p, b]]

    arm = ([0.0] * 8 + [1.2, 1.1], [g] * 8 + [p] * 2)
    np.testing.assert_allclose(evidence(*arm), [0.0, 1.0, 0.0])
    np.testing.assert_allclose(evidence(*arm, margin=None), [0.8, 0.2, 0.0])
    np.testing.assert_allclose(evidence(*arm, margin=1.25), [0.8, 0.2, 0.0])  # the floor within the margin
    np.testing.assert_allclose(evidence([0.0] * 8 + [0.08, 0.09], [g] * 8 + [p] * 2), [0.8, 0.2, 0.0])  # a foot
    # the floor keeps its votes where any of its points lies within the margin of the top: 1.15 against 1.2
    np.testing.assert_allclose(evidence([0.0] * 4 + [1.15] * 4 + [1.2] * 2, [g] * 8 + [p] * 2), [0.8, 0.2, 0.0])
    s = SemanticClass.STAIRS  # a tread under a person's arm loses its votes like the floor
    tread = fused([0.3] * 8 + [1.2] * 2, [s] * 8 + [p] * 2)
    np.testing.assert_allclose(tread.class_evidence[0, 0, [s, p]], [0.0, 1.0])
    under_table = ([0.0] * 6 + [0.5, 0.6] + [1.0] * 2, [g] * 6 + [p] * 2 + [b] * 2)
    np.testing.assert_allclose(evidence(*under_table), [0.6, 0.2, 0.2])
    on_a_wall = ([0.0] * 2 + [0.3, 0.6, 0.9, 1.2] + [1.6] * 4, [g] * 2 + [b] * 4 + [p] * 4)
    np.testing.assert_allclose(evidence(*on_a_wall), [0.0, 0.5, 0.5])  # the floor's votes go, the wall's stay
    assert fused(*arm).classes(0.8)[0, 0] == p


def test_person_points_on_the_terrain_beside_a_cell_without_height_do_not_vote() -> None:
    """A 2 cm map whose floor (0 m) was seen in cell (2, 2) and a tread (0.3 m) in (2, 6): two person points in a cell
    without a height of its own vote only if their top stands at least dynamic_top_margin (0.1 m) above the lowest
    height of the nearest ring of cells (Chebyshev distance) that has one, searched up to dynamic_ground_search
    (0.1 m: 5 cells). A cell whose votes all go keeps no evidence (unobserved), though its points reached it."""
    g, s, p = SemanticClass.GROUND, SemanticClass.STAIRS, SemanticClass.PERSON

    def person_evidence(cell: tuple[int, int], top: float, params: FusionConfig | None = None) -> float:
        emap = DenseView(GridGeometry(rows=14, cols=16, resolution=0.02, origin_xy=(0.0, 0.0)))
        seen = HeightMeasurements(
            np.array([0.05, 0.13], np.float32), np.array([0.05, 0.05], np.float32), np.array([0.0, 0.3], np.float32),
            np.full(2, 1e-4, np.float32), np.array([g, s], np.uint8),
        )  # fmt: skip
        fuse(emap.tiles, seen, FusionConfig())
        x, y = np.float32(cell[1] * 0.02 + 0.01), np.float32(cell[0] * 0.02 + 0.01)
        person = HeightMeasurements(
            np.full(2, x), np.full(2, y), np.array([top - 0.01, top], np.float32), np.full(2, 1e-4, np.float32),
            np.full(2, p, np.uint8),
        )  # fmt: skip
        assert fuse(emap.tiles, person, params or FusionConfig()) == 2
        assert np.isnan(emap.height[cell])
        return float(emap.class_evidence[cell][p])

    assert FusionConfig().dynamic_top_margin == 0.1 and FusionConfig().dynamic_ground_search == 0.1
    assert person_evidence((2, 3), 0.05) == 0.0  # beside the floor: the floor labelled person
    assert person_evidence((2, 3), 0.09) == 0.0
    assert person_evidence((2, 3), 0.11) == 1.0  # above the margin: a person
    assert person_evidence((4, 4), 0.05) == 0.0  # the floor two cells away on the diagonal: ring 2
    assert person_evidence((2, 7), 0.35) == 0.0  # on the tread in ring 1 (the floor in ring 5 is not the terrain)
    assert person_evidence((2, 7), 0.45) == 1.0
    assert person_evidence((2, 7), 0.05) == 0.0  # lower than the tread counts as on the terrain too
    assert person_evidence((2, 4), 0.35) == 1.0  # floor and tread both in ring 2: the lowest, the floor
    assert person_evidence((2, 11), 0.35) == 0.0  # the tread 5 cells away, in the next 8-cell tile: the last ring
    assert person_evidence((2, 12), 0.05) == 1.0  # the tread 6 cells away: beyond the search, no terrain
    assert person_evidence((9, 2), 0.05) == 1.0  # the floor 7 rows away
    assert person_evidence((2, 3), 0.05, FusionConfig(dynamic_ground_search=0.0)) == 1.0
    assert person_evidence((2, 3), 0.05, FusionConfig(dynamic_top_margin=None)) == 1.0
    emap = DenseView(GridGeometry(rows=1, cols=2, resolution=0.02, origin_xy=(0.0, 0.0)))
    both = HeightMeasurements(
        np.array([0.01, 0.03, 0.03], np.float32), np.full(3, 0.01, np.float32), np.array([0.0, 0.02, 0.03], np.float32),
        np.full(3, 1e-4, np.float32), np.array([g, p, p], np.uint8),
    )  # fmt: skip
    fuse(emap.tiles, both, FusionConfig())  # within one frame the floor beside has no height yet: the person votes
    assert emap.classes(0.8).tolist() == [[g, p]]
    fuse(emap.tiles, both, FusionConfig())  # the next frame reads the floor's height: the person only decays
    assert emap.class_evidence[0, 1, p] == pytest.approx(FusionConfig().dynamic_decay)


def test_walkable_merge_labels_ground_stairs_mixtures_walkable_only() -> None:
    g, s, p, o = SemanticClass.GROUND, SemanticClass.STAIRS, SemanticClass.PERSON, SemanticClass.OBSTACLE
    # 60/40 ground/stairs, 30/70, 60/20/20 with a person (walkable share exactly 80 %), 50/50
    emap = _fused_row(
        {0: [g] * 6 + [s] * 4, 1: [g] * 3 + [s] * 7, 2: [g] * 6 + [s] * 2 + [p] * 2, 3: [g] * 5 + [s] * 5}
    )
    assert emap.classes(0.8).tolist() == [[o, o, o, o]]
    assert emap.classes(0.8, merge_walkable=True).tolist() == [[g, s, o, g]]


def test_a_person_standing_on_the_floor_holds_a_mixed_cell_by_the_dynamic_share() -> None:
    g, s, p, b, o = (
        SemanticClass.GROUND, SemanticClass.STAIRS, SemanticClass.PERSON, SemanticClass.BACKGROUND,
        SemanticClass.OBSTACLE,
    )  # fmt: skip
    # person/ground 60/40, person/stairs 50/50 (exactly the share), person/ground 40/60, person/ground/wall 60/20/20
    emap = _fused_row(
        {0: [p] * 6 + [g] * 4, 1: [p] * 5 + [s] * 5, 2: [p] * 4 + [g] * 6, 3: [p] * 6 + [g] * 2 + [b] * 2}
    )
    assert emap.classes(0.8, dynamic=[p], dynamic_share=0.5).tolist() == [[p, p, o, o]]
    assert emap.classes(0.8, dynamic=[p], dynamic_share=0.4).tolist() == [[p, p, p, o]]  # 60% walkable + 40% > 80%
    assert emap.classes(0.8, dynamic=[p], dynamic_share=0.55).tolist() == [[p, o, o, o]]
    assert emap.classes(0.8).tolist() == [[o, o, o, o]]  # the dominance rule alone: no class above 80%
    assert emap.classes(0.8, dynamic=[], dynamic_share=0.5).tolist() == [[o, o, o, o]]
    merged = emap.classes(0.8, merge_walkable=True, dynamic=[p], dynamic_share=0.5)
    assert merged.tolist() == [[p, p, o, o]]  # no mixture here is 80% walkable, so the merge changes nothing
    d = SemanticClass.DOOR
    # two dynamic classes: the strongest holds the cell; the walkable merge goes first
    two = _fused_row({0: [d] * 6 + [g] * 4, 1: [p] * 5 + [d] * 1 + [g] * 4, 2: [g] * 5 + [s] * 4 + [p] * 1})
    assert two.classes(0.8, dynamic=[p, d], dynamic_share=0.5).tolist()[0][:2] == [d, p]
    assert two.classes(0.8, dynamic=[p, d], dynamic_share=0.1).tolist()[0][2] == p
    assert two.classes(0.8, merge_walkable=True, dynamic=[p, d], dynamic_share=0.1).tolist()[0][2] == g


def test_person_then_floor_decays_to_ground() -> None:
    params = FusionConfig(dynamic_classes=())  # the person's heights are fused too, so the height follows below
    lam, dom = params.class_decay, params.class_dominance
    emap = _one_cell()
    for _ in range(50):
        fuse(emap.tiles, _at_cell([1.7] * 10, [1e-4] * 10, [SemanticClass.PERSON] * 10), params)
    assert emap.classes(dom)[0, 0] == SemanticClass.PERSON
    person = sum(lam**j for j in range(50))
    # after k floor frames: ground share = S_k / (λ^k·P + S_k) with S_k = Σ_{j<k} λ^j
    expected_k = next(k for k in range(1, 200) if (s := sum(lam**j for j in range(k))) / (lam**k * person + s) > dom)
    seen = []
    for _ in range(expected_k):
        fuse(emap.tiles, _at_cell([0.0] * 10, [1e-4] * 10), params)
        seen.append(int(emap.classes(dom)[0, 0]))
    assert seen[-1] == SemanticClass.GROUND and SemanticClass.GROUND not in seen[:-1]
    assert emap.height[0, 0] == pytest.approx(0.0, abs=1e-6)  # the height followed the floor as well


def test_a_dynamic_class_seen_gone_fades_by_dynamic_decay() -> None:
    """Person dynamic (the default): 50 person frames, then floor frames; the person's evidence fades by
    dynamic_decay per floor frame (the floor's own by class_decay), so the cell turns ground after the k the
    geometric sums give: 6 frames at 0.7 (the default), 4 at 0.5, against 16 when both decay alike."""
    g, p = SemanticClass.GROUND, SemanticClass.PERSON

    def floor_frames_to_ground(params: FusionConfig) -> tuple[int, list[int]]:
        lam, lam_d, dom = params.class_decay, params.dynamic_decay, params.class_dominance
        person = sum(lam**j for j in range(50))  # seen in every one of its frames: class_decay
        expected = next(
            k for k in range(1, 200) if (s := sum(lam**j for j in range(k))) / (lam_d**k * person + s) > dom
        )
        emap = _one_cell()
        for _ in range(50):
            fuse(emap.tiles, _at_cell([1.7] * 10, [1e-4] * 10, [p] * 10), params)
        seen = []
        for _ in range(expected):
            fuse(emap.tiles, _at_cell([0.0] * 10, [1e-4] * 10, [g] * 10), params)
            seen.append(int(emap.classes(dom)[0, 0]))
        return expected, seen

    assert FusionConfig().dynamic_decay == 0.7
    for params, k in ((FusionConfig(), 6), (FusionConfig(dynamic_decay=0.5), 4), (FusionConfig(dynamic_decay=0.9), 16)):
        expected, seen = floor_frames_to_ground(params)
        assert expected == k
        assert seen[-1] == g and g not in seen[:-1]


def _person_walks_by(params: FusionConfig) -> tuple[DenseView, np.ndarray, list[int]]:
    """A flat floor (z = 0, 1 mm noise) seen from a sensor at x = -0.5 m, 1 m up, in 7 frames; in frame 3 a person
    block 0.17 m high stands at x 0.6-0.8 m, y 0.4-0.6 m, whose first half (the hole) the floor frames before never
    saw and no frame after sees again (they see x < 0.5 m only, so no ray reaches it). Returns the map, its variance
    after frame 2 and the points each frame reached a cell with."""
    geo = GridGeometry(rows=20, cols=24, resolution=0.05, origin_xy=(0.0, 0.0))
    emap, ws, rng = DenseView(geo), Workspace(), np.random.default_rng(5)
    sensor, g, p = np.array([-0.5, 0.5, 1.0]), SemanticClass.GROUND, SemanticClass.PERSON
    reached, before = [], np.empty(0)
    for frame in range(7):
        x, y = rng.uniform(0.0, 1.2 if frame < 4 else 0.5, 6000), rng.uniform(0.0, 1.0, 6000)
        block = (x >= 0.6) & (x < 0.8) & (y >= 0.4) & (y < 0.6)
        hole = block & (x < 0.7)
        keep = ~hole if frame < 3 else ~block | (frame == 3)
        x, y, block = x[keep], y[keep], block[keep]
        person = block & (frame == 3)
        h = np.where(person, 0.17, 0.0) + rng.normal(0.0, 0.001, len(x))
        labels = np.where(person, p, g).astype(np.uint8)
        meas = HeightMeasurements(
            x.astype(np.float32), y.astype(np.float32), h.astype(np.float32), np.full(len(x), 1e-6, np.float32),
            labels, sensor,
        )  # fmt: skip
        reached.append(fuse(emap.tiles, meas, params, ws))
        if frame == 2:
            before = emap.variance.copy()
    return emap, before, reached


def test_a_person_leaves_no_height_where_they_stood_but_their_class() -> None:
    """Without dynamic classes the cells only the person was seen in keep the block's 0.17 m for good; with person
    dynamic they hold no height (a hole that inpainting fills with the floor), the cells seen before keep the floor
    unchanged (not gated and inflated), and the class evidence of all of them says person."""
    hole, seen = np.s_[8:12, 12:14], np.s_[8:12, 14:16]  # rows (y) and cols (x) of the block's two halves
    static, _, _ = _person_walks_by(FusionConfig(dynamic_classes=()))
    assert static.height[hole] == pytest.approx(0.17, abs=0.003)
    assert static.count[hole].min() > 0
    emap, before, reached = _person_walks_by(FusionConfig())
    assert FusionConfig().dynamic_classes == ("person",)
    assert np.isnan(emap.height[hole]).all() and np.isnan(emap.variance[hole]).all()
    assert (emap.count[hole] == 0).all()
    assert (emap.classes(0.8)[hole] == SemanticClass.PERSON).all()
    filled = inpaint_holes(emap.height, 0.05, InpaintConfig())
    assert filled.inpainted[hole].all() and np.abs(filled.elevation[hole]).max() < 0.003
    assert np.abs(emap.height[seen]).max() < 0.003
    np.testing.assert_array_equal(emap.variance[seen], before[seen])  # no update, no inflation by the gate
    assert (static.variance[seen] > before[seen]).all()  # the gate inflated them without dynamic classes
    assert (emap.class_evidence[seen][..., SemanticClass.PERSON] == 1.0).all()  # one person frame, not decayed yet
    assert reached[3] == 6000  # every point of frame 3 reached a cell (the person's cast their class votes)


def _scene_map(scene: StepScene, shuffle: bool = False) -> DenseView:
    frame = scene.frame()
    cloud = semantic_cloud(frame, frame.ground_truth.class_image, max_depth=8.0)
    meas = compute_heights(cloud, scene.pose(), np.zeros((3, 3)), SensorConfig(), frame.depth_to_color)
    if shuffle:
        order = np.random.default_rng(0).permutation(len(meas))
        meas = HeightMeasurements(*(a[order] for a in (meas.x, meas.y, meas.height, meas.variance, meas.labels)))
    emap = DenseView(GridGeometry(rows=100, cols=120, resolution=0.05, origin_xy=(0.0, -2.5)))
    fuse(emap.tiles, meas, FusionConfig())
    return emap


def test_one_step_scene_gives_the_exact_map_in_any_point_order() -> None:
    """Cells with one surface do not depend on the point order; the riser's cells (two surfaces, clustered in
    order) are the exception."""
    scene = StepScene(camera_height=1.0, pitch=0.6, step_x=2.0, step_height=0.15)
    emap = _scene_map(scene)
    assert_exact_step_map(emap, scene)

    shuffled = _scene_map(scene, shuffle=True)
    assert_exact_step_map(shuffled, scene)
    x, _ = emap.geometry.cell_centres()
    one_surface = np.abs(x - scene.step_x) > emap.geometry.resolution
    np.testing.assert_allclose(shuffled.height[:, one_surface], emap.height[:, one_surface], rtol=1e-6, equal_nan=True)
    np.testing.assert_allclose(
        shuffled.variance[:, one_surface], emap.variance[:, one_surface], rtol=1e-5, equal_nan=True
    )
    np.testing.assert_array_equal(shuffled.count[:, one_surface], emap.count[:, one_surface])
    np.testing.assert_allclose(shuffled.class_evidence, emap.class_evidence, rtol=1e-6)


def test_noisy_floor_errors_match_the_fused_variance() -> None:
    """Single-frame cells: (ĥ − 0)/σh over many cells is standard normal when the variance is right."""
    scene = StepScene(camera_height=1.0, pitch=0.7)
    frame = scene.frame()
    noise = SensorConfig(lateral=0.0)  # the simulation below perturbs depth only
    rng = np.random.default_rng(5)
    d = frame.depth
    frame.depth = np.where(d > 0, d + rng.normal(0, 1, d.shape) * noise.axial_std(d), 0).astype(np.float32)
    cloud = semantic_cloud(frame, frame.ground_truth.class_image, max_depth=4.0)
    meas = compute_heights(cloud, scene.pose(), np.zeros((3, 3)), noise, frame.depth_to_color)
    emap = DenseView(GridGeometry(rows=60, cols=60, resolution=0.05, origin_xy=(0.5, -1.5)))
    fuse(emap.tiles, meas, FusionConfig(min_variance=1e-12))
    z = emap.height[emap.count > 0] / np.sqrt(emap.variance[emap.count > 0])
    assert z.size > 1000
    # inverse-variance weights computed from noisy depths bias the mean by ~0.1 σ (deeper points weigh less)
    assert abs(z.mean()) < 0.2 and abs(z.std() - 1.0) < 0.1


@pytest.mark.parametrize(
    ("resolution", "dynamic"),
    [(0.1, ()), (0.05, ("person", "door"))],  # 0.05: more cells than the registration samples, some only dynamic
)
def test_kernel_matches_numpy_reference_over_frames(resolution: float, dynamic: tuple[str, ...]) -> None:
    """Registration against the map, two surfaces in the cells of a step, a gated frame, rays through a raised
    block and points of dynamic classes (class votes only)."""
    rng = np.random.default_rng(11)
    params = FusionConfig(visibility_rays=400, registration=True, dynamic_classes=dynamic)
    geo = GridGeometry(
        rows=round(3 / resolution), cols=round(4 / resolution), resolution=resolution, origin_xy=(-2.0, -1.5)
    )
    emap = DenseView(geo)
    ref = (emap.height.copy(), emap.variance.copy(), emap.count.copy(), emap.class_evidence.copy())
    ref_offset = np.zeros((3, 3))
    off = tuple(a.copy() for a in ref), np.zeros((3, 3))  # the reference without the terrain rule, which must differ
    off_params = params.model_copy(update={"dynamic_ground_search": 0.0})
    sensor = np.array([-2.5, 0.0, 0.6])
    prior = np.diag([1e-4, 1.2e-5, 1.2e-5])  # 1 cm, 0.2°
    ws = Workspace()
    for frame in range(6):
        n = 20000
        x = rng.uniform(-2.2 if frame < 2 else -0.9, 2.2, n).astype(np.float32)  # some points fall outside the grid
        y = rng.uniform(-1.7, 1.7, n).astype(np.float32)
        step = np.where(x > 0.53, 0.15, 0.0)  # the step's edge lies inside a column of cells
        block = 0.8  # a block on x < -1, seen in two frames; later frames see through it (it went away)
        pose_error = rng.multivariate_normal(np.zeros(3), prior)  # the frame's (dz, a, b) about the sensor
        offset = pose_error[0] + pose_error[1] * (x - sensor[0]) + pose_error[2] * (y - sensor[1])
        h = (0.02 * x + step + np.where(x < -1.0, block, 0.0) + offset + rng.normal(0, 0.01, n)).astype(np.float32)
        h[frame::50] += np.float32(0.4 if frame == 3 else 0.0)  # scattered outliers; one frame with a gated jump
        var = rng.uniform(1e-5, 1e-3, n).astype(np.float32)
        labels = rng.integers(0, 5, n).astype(np.uint8)
        fuse(emap.tiles, HeightMeasurements(x, y, h, var, labels, sensor, prior), params, ws)
        col, row = (
            np.floor((x - np.float32(-2.0)) / np.float32(resolution)),
            np.floor((y - np.float32(-1.5)) / np.float32(resolution)),
        )
        valid = np.flatnonzero((row >= 0) & (row < geo.rows) & (col >= 0) & (col < geo.cols))
        stride = n // params.visibility_rays
        rays = valid[valid % stride == (frame + 1) % stride]
        numpy_clear_seen_through(ref, geo.origin_xy, geo.resolution, (x[rays], y[rays], h[rays]), sensor, params)
        numpy_fuse(ref, geo.origin_xy, geo.resolution, (x, y, h, var, labels), params, (sensor, prior, ref_offset))
        numpy_clear_seen_through(off[0], geo.origin_xy, geo.resolution, (x[rays], y[rays], h[rays]), sensor, params)
        numpy_fuse(off[0], geo.origin_xy, geo.resolution, (x, y, h, var, labels), off_params, (sensor, prior, off[1]))
    xs, ys = geo.cell_centres()
    block_cells = emap.height[np.abs(ys) < 0.5][:, (xs > -1.9) & (xs < -1.1)]
    assert np.isnan(block_cells).all()  # not measured again: cleared by the rays that passed below their top
    votes_only = np.isnan(emap.height) & (emap.class_evidence.sum(axis=2) > 0)  # cells only dynamic points reached
    assert votes_only.any() == bool(dynamic)
    assert (np.abs(off[0][3] - ref[3]).max() > 0.1) == bool(dynamic)  # the terrain rule dropped votes
    np.testing.assert_allclose(emap.height, ref[0], rtol=1e-5, atol=1e-6, equal_nan=True)
    np.testing.assert_allclose(emap.variance, ref[1], rtol=1e-4, equal_nan=True)
    np.testing.assert_array_equal(emap.count, ref[2])
    np.testing.assert_allclose(emap.class_evidence, ref[3], rtol=1e-5)
    np.testing.assert_allclose(ws.array("fusion.map_offset", (3, 3), np.float64), ref_offset, rtol=1e-9)


def test_registration_splits_a_frame_offset_with_the_map_by_their_pose_variances() -> None:
    """Two exact frames of a flat floor from one sensor position, the second raised by a plane θ (a pose error):
    with the map resting on one frame of the same pose prior, the offset of the second frame is as likely its own
    as the map's, so half of it is removed (K = Σ(Σ + Σ)⁻¹); the cells only the second frame sees get θ/2, and
    their variance is that of the remaining half, Σ/2, at the cell. Without registration they keep all of θ."""
    geo = GridGeometry(rows=40, cols=60, resolution=0.05, origin_xy=(0.0, -1.0))
    sensor = np.array([-0.5, 0.2, 1.0])
    prior = np.diag([1e-4, 1.2e-5, 1.2e-5])
    theta = np.array([0.012, -0.004, 0.003])  # 1.2 cm up, tilted: within the bound of 4σ of θ's spread
    xs, ys = geo.cell_centres()
    gx, gy = (g.ravel().astype(np.float32) for g in np.meshgrid(xs, ys))
    first, second = gx < 1.5, np.ones(gx.shape, bool)  # the second frame sees farther
    for registration in (True, False):
        emap, ws = DenseView(geo), Workspace()
        params = FusionConfig(registration=registration, min_variance=1e-12)
        for k, seen in enumerate((first, second)):
            x = np.repeat(gx[seen], 4)
            y = np.repeat(gy[seen], 4)
            plane = theta[0] + theta[1] * (x - sensor[0]) + theta[2] * (y - sensor[1]) if k else 0 * x
            n = len(x)
            meas = HeightMeasurements(
                x, y, plane.astype(np.float32), np.full(n, 1e-6, np.float32), np.ones(n, np.uint8), sensor, prior
            )
            fuse(emap.tiles, meas, params, ws)
        only_second = (xs[None, :] > 1.5 + 1e-6) & np.ones((geo.rows, 1), bool)
        dx, dy = xs[None, :] - sensor[0], ys[:, None] - sensor[1]
        offset = theta[0] + theta[1] * dx + theta[2] * dy
        expected = offset / 2 if registration else offset
        np.testing.assert_allclose(emap.height[only_second], expected[only_second], atol=2e-5)
        if registration:
            half = prior / 2
            var = half[0, 0] + half[1, 1] * dx**2 + half[2, 2] * dy**2 + 1e-6 / 4
            np.testing.assert_allclose(emap.variance[only_second], (0.01 * var / (0.01 + var))[only_second], rtol=1e-3)


def test_the_terrain_rule_judges_a_registered_frame_in_the_map_frame() -> None:
    """A floor (0 m) seen in one frame, then again 2.4 cm higher (a pose error of the second frame, σ 1 cm), with two
    person points 0.105 m up in a cell beside it that has no height. Registration removes half the offset (the map
    rests on one frame of the same prior), so in the map's frame the points lie 0.093 m above the floor: within the
    0.1 m margin, they do not vote. Unregistered, 0.105 m stands above it and they do."""
    geo = GridGeometry(rows=20, cols=30, resolution=0.02, origin_xy=(0.0, 0.0))
    sensor, prior = np.array([-0.5, 0.2, 1.0]), np.diag([1e-4, 1.2e-5, 1.2e-5])
    xs, ys = geo.cell_centres()
    gx, gy = (g.ravel().astype(np.float32) for g in np.meshgrid(xs[xs < 0.5], ys))
    g, p = SemanticClass.GROUND, SemanticClass.PERSON
    for registration, expected in ((True, 0.0), (False, 1.0)):
        emap, ws = DenseView(geo), Workspace()
        params = FusionConfig(registration=registration)
        for raise_by, person in ((0.0, 0), (0.024, 2)):
            x = np.concatenate([np.repeat(gx, 4), np.full(person, 0.51, np.float32)])
            y = np.concatenate([np.repeat(gy, 4), np.full(person, 0.21, np.float32)])
            h = np.concatenate([np.full(4 * len(gx), raise_by), np.full(person, 0.105)]).astype(np.float32)
            labels = np.concatenate([np.full(4 * len(gx), g), np.full(person, p)]).astype(np.uint8)
            fuse(emap.tiles, HeightMeasurements(x, y, h, np.full(len(x), 1e-6, np.float32), labels, sensor, prior),
                 params, ws)  # fmt: skip
        assert np.isnan(emap.height[10, 25]) and emap.class_evidence[10, 25, p] == expected


def test_gauge_refit_moves_the_map_to_the_mean_of_all_frames_planes() -> None:
    """40 exact frames of a flat floor (z = 0) from one sensor position, each raised by its own plane (a pose
    error): the first 6 share a large one, c, the other 34 are drawn from the prior and average to zero. The
    registration lets the first frames set the map's plane (near c); the refit moves it to the mean of all 40
    planes, 6c/40 (one sensor and equal weights: the information-weighted mean is the plain one), and the map's
    offset variance becomes that of a mean of 40 frames, Σ_e/40, at each cell.

    Tolerance: the refit moves the map by a plane, so it keeps the map's departure d from a plane before it (the
    cells' Kalman gains differ with the pose variance at the cell): the error left is d less its plane fit, at most
    2·max|d| (float32 heights add ~1e-9 m)."""
    geo = GridGeometry(rows=40, cols=60, resolution=0.05, origin_xy=(0.0, -1.0))
    sensor = np.array([-0.5, 0.2, 1.0])
    prior = np.diag([1e-4, 1.2e-5, 1.2e-5])  # 1 cm, 0.2°
    common = np.array([0.012, 0.004, -0.003])  # (dz, a, b) about the sensor: 1.2σ, 1.2σ, 0.9σ
    later = np.random.default_rng(3).multivariate_normal(np.zeros(3), prior / 4, 34)
    planes = np.vstack([np.tile(common, (6, 1)), later - later.mean(axis=0)])
    xs, ys = geo.cell_centres()
    gx, gy = (g.ravel().astype(np.float32) for g in np.meshgrid(xs, ys))
    x, y = np.repeat(gx, 4), np.repeat(gy, 4)
    dx, dy = (d.ravel() for d in np.meshgrid(xs - sensor[0], ys - sensor[1]))  # of each cell, row-major
    design = np.c_[np.ones(dx.size), dx, dy]
    mean = design @ planes.mean(axis=0)  # the mean plane at each cell (6c/40: 1.8 mm at the sensor)
    errors, memory = {}, {}
    for refit in (True, False):
        emap, ws = DenseView(geo), Workspace()
        params = FusionConfig(registration=True, gauge_refit=refit)
        for theta in planes:
            h = theta[0] + theta[1] * (x - sensor[0]) + theta[2] * (y - sensor[1])
            n = len(x)
            meas = HeightMeasurements(
                x, y, h.astype(np.float32), np.full(n, 1e-6, np.float32), np.ones(n, np.uint8), sensor, prior
            )
            fuse(emap.tiles, meas, params, ws)
        memory[refit] = ws.nbytes
        before = emap.height.ravel().astype(np.float64)
        departure = before - design @ np.linalg.lstsq(design, before, rcond=None)[0]
        assert np.abs(departure).max() < 2e-4
        refit_map_offset(emap.tiles, params, ws)
        variance = emap.variance.ravel().astype(np.float64)
        add_map_offset_variance(emap.tiles, params, ws)
        errors[refit] = np.abs(emap.height.ravel() - mean).max()
        if refit:
            assert errors[refit] <= 2 * np.abs(departure).max() + 1e-8
            added = emap.variance.ravel() - variance
            np.testing.assert_allclose(
                added, prior[0, 0] / 40 + (prior[1, 1] * dx**2 + prior[2, 2] * dy**2) / 40, rtol=1e-3
            )
    assert errors[False] > 50 * errors[True]  # without the refit the map stays near the first frames' plane
    per_frame = 12 * GAUGE_SAMPLES + 4 + 11 * 8  # GAUGE_SAMPLES' docstring: the samples, their count, sensor and Σ_e
    assert 40 * per_frame <= memory[True] - memory[False] <= 2 * 40 * per_frame  # the records double as they grow


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="outlier_policy"):
        FusionConfig(outlier_policy="newest")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="min_variance"):
        FusionConfig(min_variance=0.1, max_variance=0.01)


def test_points_land_in_the_cells_of_grid_geometry() -> None:
    geo = GridGeometry(rows=7, cols=9, resolution=0.05, origin_xy=(-0.2, 0.1))
    rng = np.random.default_rng(4)
    edges_x = -0.2 + 0.05 * rng.integers(-1, 11, 3000)  # many points exactly on or next to cell edges
    edges_y = 0.1 + 0.05 * rng.integers(-1, 9, 3000)
    x = (edges_x + rng.choice([-1e-7, 0.0, 1e-7], 3000)).astype(np.float32)
    y = (edges_y + rng.choice([-1e-7, 0.0, 1e-7], 3000)).astype(np.float32)
    n = len(x)
    emap = DenseView(geo)
    fuse(
        emap.tiles,
        HeightMeasurements(x, y, np.zeros(n, np.float32), np.full(n, 1e-4, np.float32), np.ones(n, np.uint8)),
        NO_CLAMP,
    )
    row, col = geo.cell_of(x, y)
    inside = (row >= 0) & (row < geo.rows) & (col >= 0) & (col < geo.cols)
    expected = np.bincount(row[inside] * geo.cols + col[inside], minlength=geo.rows * geo.cols)
    np.testing.assert_array_equal(emap.count.reshape(-1), expected)
