"""Map accuracy against a synthetic session's ground-truth grids: height errors, semantic accuracy, IoU, coverage.

The ground-truth grid may differ from the map grid in origin and resolution: it is sampled at the map's cell
centres (the GT cell containing each centre). A discontinuity is a jump of more than half a riser between
neighbouring GT cells, or the border of the GT's known surface; a riser is a jump of 0.5 to 1.5 risers between
two traversable (ground/stairs) cells.
Floor and tread cells are scored farther than the edge margin from any discontinuity; stair edges are the
traversable cells within the margin of a riser and of no other discontinuity, other edges the remaining traversable
cells within the margin of a discontinuity (floor in front of walls, beside the flight where it is higher than a
riser, below a landing). The margin (:func:`edge_margin`)
is two cells of the coarser grid, since the GT (one ray per cell) places an edge only to within one of its cells,
plus three axial noise σ at the largest mapped depth, since depth noise along the rays smears a vertical surface
over the cells in front of it (σ ≈ 2.3 cm at 3.5 m on a D455).

Calibration: for every set, the share of its cells whose error lies within 1σ and 2σ of the map's own variance
(σ = sqrt(σh²)); a map whose variance is honest has about 68% and 95% there.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from semcli.classes import MAP_CLASSES, UNOBSERVED, SemanticClass
from semcli.frame import GridGroundTruth
from semcli.geometry import discontinuities
from semcli.pipeline.grid import ElevationMap, GridGeometry

DEFAULT_RISER_HEIGHT = 0.15
"""Riser height (m) of the default synthetic staircase, used when the session metadata does not give one."""

RISER_METADATA_KEYS = ("riser_height", "riser_height_m", "riser")


@dataclass(frozen=True)
class HeightError:
    """Height error statistics over a set of cells (nan when the set is empty)."""

    cells: int
    mean_abs_m: float
    rmse_m: float
    mean_abs_pct_riser: float
    within_1sigma: float
    """Share of the cells whose |error| ≤ σh (about 0.68 for an honest variance)."""
    within_2sigma: float
    """Share of the cells whose |error| ≤ 2σh (about 0.95)."""


@dataclass(frozen=True)
class AccuracyReport:
    """Everything the Accuracy report states about one map."""

    riser_height_m: float
    edge_margin_m: float
    floor: HeightError
    tread: HeightError
    floor_and_tread: HeightError
    stair_edges: HeightError
    other_edges: HeightError
    semantic_accuracy: float
    semantic_cells: int
    iou: dict[str, float]
    coverage: float
    """Scored cells / ground_truth_cells."""
    observed_cells: int
    ground_truth_cells: int
    """The GT's known cells at the map's resolution, all of them (not only those inside the map's box)."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (nan becomes None)."""

        def clean(v: Any) -> Any:
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            return None if isinstance(v, float) and not np.isfinite(v) else v

        return clean(asdict(self))


def riser_height(metadata: dict[str, dict[str, str]], default: float = DEFAULT_RISER_HEIGHT) -> float:
    """The staircase riser height from the session metadata, else ``default``.

    Looks for a riser key in every record, also inside values that hold JSON objects (synthetic sessions store
    the scene parameters as JSON, e.g. ``synth.scene = {"stairs": {"riser": 0.15, ...}}``)."""
    found = _find_riser(metadata)
    return default if found is None else found


def _find_riser(node: Any) -> float | None:
    if isinstance(node, str) and node.lstrip().startswith("{"):
        try:
            node = json.loads(node)
        except ValueError:
            return None
    if not isinstance(node, dict):
        return None
    for key in RISER_METADATA_KEYS:
        value = node.get(key)
        if isinstance(value, int | float | str) and not isinstance(value, bool):
            try:
                riser = float(value)
            except ValueError:
                continue
            if riser > 0:
                return riser
    for value in node.values():
        found = _find_riser(value)
        if found is not None:
            return found
    return None


def resample_ground_truth(gt: GridGroundTruth, geometry: GridGeometry) -> tuple[np.ndarray, np.ndarray]:
    """GT height (float32, nan outside) and class (uint8, UNOBSERVED outside) at each map cell centre."""
    xs, ys = geometry.cell_centres()
    gt_rows, gt_cols = gt.height.shape
    col = np.floor((xs - gt.origin_xy[0]) / gt.resolution).astype(np.int64)
    row = np.floor((ys - gt.origin_xy[1]) / gt.resolution).astype(np.int64)
    col_ok = (col >= 0) & (col < gt_cols)
    row_ok = (row >= 0) & (row < gt_rows)
    inside = row_ok[:, None] & col_ok[None, :]
    r = np.clip(row, 0, gt_rows - 1)[:, None]
    c = np.clip(col, 0, gt_cols - 1)[None, :]
    height = np.where(inside, gt.height[r, c], np.nan).astype(np.float32)
    classes = np.where(inside, gt.classes[r, c], UNOBSERVED).astype(np.uint8)
    return height, classes


def ground_truth_box(gt: GridGroundTruth, geometry: GridGeometry) -> GridGeometry:
    """The cells of ``geometry``'s grid (same resolution and alignment) that cover the whole ground truth, so that
    coverage counts the GT's cells wherever the map's box ends."""
    res = geometry.resolution
    gt_rows, gt_cols = gt.height.shape
    lo = np.floor((np.asarray(gt.origin_xy) - geometry.origin_xy) / res).astype(int)
    top = np.asarray(gt.origin_xy) + gt.resolution * np.array([gt_cols, gt_rows])
    hi = np.ceil((top - geometry.origin_xy) / res).astype(int)
    origin = (geometry.origin_xy[0] + lo[0] * res, geometry.origin_xy[1] + lo[1] * res)
    return GridGeometry(int(hi[1] - lo[1]), int(hi[0] - lo[0]), res, origin)


def height_error(errors: np.ndarray, riser: float, variance: np.ndarray) -> HeightError:
    """Mean absolute error, RMSE, mean absolute error as % of the riser height and the shares within 1σ and 2σ of
    a set of errors (m) with the map's variances (m²) of the same cells."""
    e = np.asarray(errors, np.float64)
    if e.size == 0:
        return HeightError(0, float("nan"), float("nan"), float("nan"), float("nan"), float("nan"))
    mae = float(np.abs(e).mean())
    z = np.abs(e) / np.sqrt(np.asarray(variance, np.float64))
    rmse = float(np.sqrt((e**2).mean()))
    return HeightError(int(e.size), mae, rmse, 100.0 * mae / riser, float(np.mean(z <= 1)), float(np.mean(z <= 2)))


def edge_margin(map_resolution: float, gt_resolution: float, axial_std_at_max_depth: float = 0.0) -> float:
    """Distance (m) from a GT discontinuity within which cells count as edge cells (see the module docstring)."""
    return 2 * max(map_resolution, gt_resolution) + 3 * axial_std_at_max_depth


def near(mask: np.ndarray, resolution: float, margin: float) -> np.ndarray:
    """Cells whose centre lies closer than ``margin`` (m) to the centre of a cell in ``mask``."""
    if not mask.any():
        return np.zeros(mask.shape, bool)
    return ndimage.distance_transform_edt(~mask, sampling=resolution) < margin


def evaluate(
    emap: ElevationMap, classes: np.ndarray, gt: GridGroundTruth, riser: float, margin: float | None = None
) -> AccuracyReport:
    """Score a fused map and its class layer against the ground truth (see the module docstring).

    ``margin`` (m) defaults to :func:`edge_margin` without the noise term."""
    res = emap.geometry.resolution
    margin = edge_margin(res, gt.resolution) if margin is None else margin
    gt_h, gt_c = resample_ground_truth(gt, emap.geometry)
    gt_valid = np.isfinite(gt_h) & (gt_c != UNOBSERVED)
    observed = (emap.count > 0) & np.isfinite(emap.height)
    scored = observed & gt_valid

    ground = gt_c == SemanticClass.GROUND
    stairs = gt_c == SemanticClass.STAIRS
    traversable = gt_valid & (ground | stairs)
    risers = discontinuities(gt_h, riser / 2, traversable) & ~discontinuities(gt_h, 1.5 * riser, traversable)
    scene_border = gt_valid & ndimage.binary_dilation(~gt_valid)  # beyond it the GT knows no surface (outer walls)
    jumps = discontinuities(gt_h, riser / 2, gt_valid)
    any_edge = near(jumps | scene_border, res, margin)
    riser_cells = near(risers, res, margin) & ~near((jumps & ~risers) | scene_border, res, margin)
    err = emap.height.astype(np.float64) - gt_h
    var = emap.variance.astype(np.float64)

    floor = scored & ground & ~any_edge
    tread = scored & stairs & ~any_edge
    edges = scored & traversable & riser_cells
    other_edges = scored & traversable & any_edge & ~riser_cells

    # The map calls unlabelled (background) evidence obstacle, so the GT background class is scored as obstacle.
    gt_map_c = np.where(gt_c == SemanticClass.BACKGROUND, np.uint8(SemanticClass.OBSTACLE), gt_c)
    sem = (classes != UNOBSERVED) & gt_valid
    pred, truth = classes[sem], gt_map_c[sem]
    iou: dict[str, float] = {}
    for c in MAP_CLASSES:
        union = int(np.count_nonzero((pred == c) | (truth == c)))
        inter = int(np.count_nonzero((pred == c) & (truth == c)))
        iou[c.name.lower()] = inter / union if union else float("nan")
    all_h, all_c = resample_ground_truth(gt, ground_truth_box(gt, emap.geometry))
    n_gt = int(np.count_nonzero(np.isfinite(all_h) & (all_c != UNOBSERVED)))
    return AccuracyReport(
        riser_height_m=riser,
        edge_margin_m=margin,
        floor=height_error(err[floor], riser, var[floor]),
        tread=height_error(err[tread], riser, var[tread]),
        floor_and_tread=height_error(err[floor | tread], riser, var[floor | tread]),
        stair_edges=height_error(err[edges], riser, var[edges]),
        other_edges=height_error(err[other_edges], riser, var[other_edges]),
        semantic_accuracy=float(np.mean(pred == truth)) if pred.size else float("nan"),
        semantic_cells=int(pred.size),
        iou=iou,
        coverage=int(np.count_nonzero(scored)) / n_gt if n_gt else float("nan"),
        observed_cells=int(np.count_nonzero(observed)),
        ground_truth_cells=n_gt,
    )
