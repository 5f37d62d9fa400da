"""One build-map run: a session through the staged pipeline into the map files and reports in a folder."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from semcli import notices
from semcli.atomic import output_folder, output_set
from semcli.config import REPO_ROOT, BuildMapConfig
from semcli.frame import Frame
from semcli.pipeline.accuracy import AccuracyReport
from semcli.pipeline.checks import RunChecks
from semcli.pipeline.cloud import SemanticCloud, write_ply
from semcli.pipeline.export import OUTPUT_FILES, choose_map_file, export_outputs
from semcli.pipeline.inpaint import inpaint_holes
from semcli.pipeline.maptiles import TILES_FILE
from semcli.pipeline.plots import class_palette
from semcli.pipeline.report import build_report, score
from semcli.pipeline.run import RunResult, run_pipeline
from semcli.pipeline.segment import Segmenter, make_segmenter
from semcli.pipeline.terrain_outputs import terrain_summary
from semcli.pipeline.timing import TimingReport, machine_info, summarize
from semcli.pipeline.traversability import terrain
from semcli.session.checks import FrameChecks
from semcli.session.frames import open_source

SAMPLE_MODEL = REPO_ROOT / "sample_data" / "segmenter.pt"
OUTPUT_NAMES = (*OUTPUT_FILES, TILES_FILE, "clouds")
"""What an output folder of build-map may hold (an existing folder with other files is not replaced)."""


@dataclass(frozen=True)
class BuiltMap:
    """What a run wrote besides the map files: report.json's content and the timing summary."""

    report: dict[str, Any]
    timing: TimingReport


def map_session(
    session: Path,
    cfg: BuildMapConfig,
    out: Path,
    *,
    config_file: Path | None = None,
    ply: bool = False,
    console: Console | None = None,
) -> BuiltMap:
    """Map ``session`` with ``cfg`` and write every output into ``out``; ``console`` shows progress.

    The outputs are written into a hidden sibling folder that replaces ``out`` as a whole at the end (an earlier
    run's folder stays until then); warnings (the recording's, the checks') go to stderr through semcli.notices,
    are counted in report.json and are errors with ``checks.strict``.
    """
    with notices.collecting(strict=cfg.checks.strict) as notes, output_set(out, OUTPUT_NAMES) as stage:
        return _map_into(session, cfg, stage, notes, config_file=config_file, ply=ply, console=console)


def _map_into(
    session: Path,
    cfg: BuildMapConfig,
    out: Path,
    notes: notices.Notices,
    *,
    config_file: Path | None,
    ply: bool,
    console: Console | None,
) -> BuiltMap:
    """The run of :func:`map_session`, writing into the staging folder ``out``."""
    ckpt, seg = segmenter_of(cfg, session)
    on_cloud = ply_writer(cfg, out, lambda frame: f"frame_{frame.index:06d}.ply") if ply else None
    checks = RunChecks(cfg, str(session))
    with open_source(session) as source:
        for code, message in source.notices:
            notices.warn(code, message)
        result = run_pipeline(
            map(FrameChecks(source), source.frames()),
            cfg,
            seg,
            total_frames=len(source),
            session=str(session),
            console=console,
            on_cloud=on_cloud,
            needs_color=ckpt is not None,
            on_frame=checks.frame,
        )
        checked = checks.finish(result.emap, len(result.durations_ns), result.points)
        classes = result.classes()
        timing = summarize(result.durations_ns, machine_info(), read_ns=result.read_ns)
        accuracy, gt_grids = score(result, cfg, classes, source.ground_truth_grid, source.metadata)
        inputs = {"session": str(session), "session_metadata": source.metadata, "recovered": source.recovered}
        inputs |= {"warnings": source.warnings, "bad_transforms": source.bad_transforms}
        inputs |= {"clock_jumps": {j.stream: j.count for j in source.clock_jumps}}
        inputs |= {"frames_in_session": len(source), "config_file": str(config_file) if config_file else None}
        inputs |= {"segmenter": cfg.segmenter.kind, "model": str(ckpt) if ckpt else None}
        inputs |= {"depth": "aligned to color" if source.aligned else "raw (registered to color for the segmenter)"}
    return write_map(out, cfg, notes, result, classes, inputs, checked, accuracy, gt_grids, timing)


def ply_writer(cfg: BuildMapConfig, out: Path, name: Callable[[Frame], str]) -> Callable[[Frame, SemanticCloud], None]:
    """run_pipeline's ``on_cloud`` for ``--ply``: each frame's semantic cloud as out/clouds/<name(frame)>, in the
    configured class colours."""
    palette = class_palette(cfg.colors.model_dump())
    folder = output_folder(out / "clouds")

    def on_cloud(frame: Frame, cloud: SemanticCloud) -> None:
        write_ply(folder / name(frame), cloud, palette)

    return on_cloud


def segmenter_of(cfg: BuildMapConfig, session: str | Path) -> tuple[Path | None, Segmenter]:
    """The run's checkpoint (None unless ``segmenter.kind`` is model) and segmenter; ``session`` labels its errors."""
    ckpt = (cfg.segmenter.model or SAMPLE_MODEL) if cfg.segmenter.kind == "model" else None
    return ckpt, make_segmenter(
        cfg.segmenter.kind, ckpt, cfg.segmenter.score_threshold, session=session, depth_guide=cfg.segmenter.depth_guide
    )


def write_map(
    out: Path,
    cfg: BuildMapConfig,
    notes: notices.Notices,
    result: RunResult,
    classes: np.ndarray,
    inputs: dict[str, Any],
    checked: dict[str, Any],
    accuracy: AccuracyReport | None,
    gt_grids: tuple[np.ndarray, np.ndarray] | None,
    timing: TimingReport,
    sections: dict[str, Any] | None = None,
) -> BuiltMap:
    """The map's terrain, report.json (plus ``sections``, e.g. a merge's sessions) and every output file written
    into ``out`` (a run's last step)."""
    inpainting = inpaint_holes(result.emap.height, cfg.map.resolution, cfg.inpaint)
    ground = terrain(inpainting.elevation, classes, cfg.map.resolution, cfg.robot)
    report = build_report(inputs, cfg, result, classes, accuracy, timing.to_dict())
    report["terrain"] = terrain_summary(ground, inpainting, cfg.map.resolution)
    report |= {"checks": checked, "warnings": notes.summary(), **(sections or {})}
    map_file = choose_map_file(cfg.outputs, result.emap.geometry)
    box_cells = result.emap.geometry.rows * result.emap.geometry.cols
    report["map_file"] = {"name": map_file, "choice": cfg.outputs.map_file, "box_cells": box_cells}
    export_outputs(
        out,
        result,
        classes,
        colors=cfg.colors.model_dump(),
        config=cfg.model_dump(mode="json"),
        report=report,
        timing=timing.to_dict(),
        terrain=ground,
        inpainting=inpainting,
        ground_truth=gt_grids,
        map_file=map_file,
    )
    return BuiltMap(report, timing)
