"""What a build-map run reports: the accuracy against a synthetic session's ground truth, report.json's content
and the summary table printed after the timing table."""

from __future__ import annotations

import datetime as dt
from typing import Any

import numpy as np
from rich.table import Table

from semcli import __version__
from semcli.classes import MAP_CLASSES, UNOBSERVED, SemanticClass
from semcli.config import BuildMapConfig
from semcli.frame import GridGroundTruth
from semcli.pipeline import accuracy as acc
from semcli.pipeline.accuracy import AccuracyReport
from semcli.pipeline.run import DROP_REASONS, RunResult
from semcli.segmentation.semantic import semantic_metrics


def score(
    result: RunResult,
    cfg: BuildMapConfig,
    classes: np.ndarray,
    ground_truth: GridGroundTruth | None,
    metadata: dict[str, Any],
) -> tuple[AccuracyReport | None, tuple[np.ndarray, np.ndarray] | None]:
    """The accuracy report and the ground truth resampled onto the map grid, when the session has ground truth."""
    if ground_truth is None:
        return None, None
    noise_far = float(cfg.sensor.axial_std(cfg.cloud.max_depth))
    margin = acc.edge_margin(cfg.map.resolution, ground_truth.resolution, noise_far)
    accuracy = acc.evaluate(result.emap, classes, ground_truth, acc.riser_height(metadata), margin)
    return accuracy, acc.resample_ground_truth(ground_truth, result.emap.geometry)


def summary_table(report: dict[str, Any]) -> Table:
    """The map summary printed after the timing table: frames, area and, with ground truth, the accuracy."""
    table = Table(title="Map", title_justify="left", show_header=False)
    fr, cov = report["frames"], report["coverage"]
    skipped = "".join(f", {n} skipped: {reason}" for reason, n in fr["skipped"].items())
    empty = fr["processed"] - fr["mapped"]
    empty_note = f", {empty} put no point in the map" if empty else ""
    table.add_row("frames mapped", f"{fr['mapped']} of {fr['read']} read{skipped}{empty_note}")
    pts = report["points"]
    table.add_row("points fused", f"{pts['fused']:,} of {pts['read']:,} depth pixels read")
    for reason, n in pts["dropped"].items():
        if n:
            table.add_row(f"dropped: {reason.replace('_', ' ')}", f"{n:,} ({100 * n / pts['read']:.1f}%)")
    table.add_row("observed area", f"{cov['observed_area_m2']:.2f} m² ({cov['observed_cells']} cells)")
    if mf := report.get("map_file"):
        how = "dense arrays" if mf["name"] == "map.npz" else "per tile"
        table.add_row(
            "map file", f"{mf['name']} ({how}; map box {mf['box_cells']:,} cells, outputs.map_file {mf['choice']})"
        )
    if report.get("segmenter_pixel_accuracy") is not None:
        table.add_row(
            "segmenter pixel accuracy", f"{100 * report['segmenter_pixel_accuracy']:.2f}% (vs recorded labels)"
        )
        ious = {k: v for k, v in report["segmenter_pixel_iou"].items() if v is not None}
        table.add_row("segmenter pixel IoU", ", ".join(f"{k} {100 * v:.1f}%" for k, v in ious.items()))
    a = report.get("accuracy")
    if a:
        for name in ("floor", "tread", "floor_and_tread", "stair_edges", "other_edges"):
            e = a[name]
            if e["cells"]:
                table.add_row(
                    f"height error {name.replace('_', ' ')}",
                    f"MAE {1e3 * e['mean_abs_m']:.2f} mm, RMSE {1e3 * e['rmse_m']:.2f} mm, "
                    f"{e['mean_abs_pct_riser']:.2f}% of riser, {100 * e['within_1sigma']:.0f}% / "
                    f"{100 * e['within_2sigma']:.0f}% within 1σ / 2σ ({e['cells']} cells)",
                )
        if a["semantic_accuracy"] is not None:
            table.add_row(
                "semantic cell accuracy", f"{100 * a['semantic_accuracy']:.2f}% ({a['semantic_cells']} cells)"
            )
        ious = ", ".join(f"{k} {100 * v:.1f}%" for k, v in a["iou"].items() if v is not None)
        table.add_row("IoU", ious)
        table.add_row("coverage of the scene", f"{100 * a['coverage']:.1f}%")
        table.add_row("edge margin", f"{100 * a['edge_margin_m']:.1f} cm (cells nearer a height jump are edges)")
    return table


def build_report(
    inputs: dict[str, Any],
    cfg: BuildMapConfig,
    result: RunResult,
    classes: np.ndarray,
    accuracy: AccuracyReport | None,
    timing: dict[str, Any],
) -> dict[str, Any]:
    """report.json: inputs, config, frames (read, through the stages, mapped = put a point in a cell, skipped),
    points (depth pixels read, fused into cells, dropped by reason), map geometry, coverage, accuracy, the model
    segmenter's per-pixel accuracy and per-class IoU against recorded labels (None without them), timing."""
    g = result.emap.geometry
    matrix = result.segmenter_confusion
    segmenter = semantic_metrics(matrix, [c.name.lower() for c in SemanticClass][1:]) if matrix.any() else None
    observed = int(np.count_nonzero(result.emap.count))
    counts = {c.name.lower(): int(np.count_nonzero(classes == c)) for c in MAP_CLASSES}
    return {
        "semcli_version": __version__,
        "created_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "inputs": inputs,
        "config": cfg.model_dump(mode="json"),
        "frames": {
            "in_session": inputs["frames_in_session"],
            "read": result.frames_read,
            "processed": len(result.durations_ns),
            "mapped": result.frames_mapped,
            "skipped": result.skipped,
        },
        "points": {
            "read": result.points + sum(result.dropped.values()),
            "fused": result.points,
            "dropped": result.dropped,
            "dropped_reasons": DROP_REASONS,
        },
        "map": {"rows": g.rows, "cols": g.cols, "resolution_m": g.resolution, "origin_xy": list(g.origin_xy)},
        "coverage": {
            "observed_cells": observed,
            "observed_area_m2": observed * g.resolution**2,
            "classified_cells": int(np.count_nonzero(classes != UNOBSERVED)),
            "class_cells": counts,
        },
        "accuracy": accuracy.to_dict() if accuracy is not None else None,
        "segmenter_pixel_accuracy": segmenter["pixel_accuracy"] if segmenter else None,
        "segmenter_pixel_iou": segmenter["iou"] if segmenter else None,
        "timing": {k: timing[k] for k in ("frames", "total", "rate_hz")},
    }
