"""The long-session benchmark: a 100 m synthetic walk (semcli synth --scene walk, 160x90) mapped with its
recorded labels; time per frame of the map stages and peak memory at 10%, 50% and 100% of the session.

Per-frame time comes from one run over the whole walk (the mean over the 10% of frames that end at each mark).
Peak memory comes from a fresh process per mark that maps the walk up to it: its peak RSS, the RSS before
mapping (imports), and the bytes of anonymous memory (RSS without the mapped session file) per observed cell
beyond those after the first frame (compiled kernels loaded, scratch and tile pool reserved). The map is the default
unbounded tiled map; the allocated-vs-observed cells for other tile sizes come from the observed cells.
``SEMCLI_WALK_SESSION=PATH`` maps an already rendered walk;
``python benchmarks/bench_long_walk.py [--frames N] [--session PATH]`` runs it outside pytest (a smoke run).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import resource
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

MARKS = (0.1, 0.5, 1.0)
TILE_SIZES = (16, 32, 64, 128)
WIDTH, HEIGHT = 160, 90


def render_walk(folder: Path, frames: int | None = None) -> Path:
    """The seed-0 walk at 160x90 (all of it, or its first ``frames`` frames) as folder/walk.mcap."""
    from semcli.synth.session import SessionSpec
    from semcli.synth.walk import write_walk

    path = folder / "walk.mcap"
    write_walk(path, SessionSpec(seed=0, width=WIDTH, height=HEIGHT, color_format="jpeg"), frames)
    return path


def peak_rss() -> int:
    """This process's peak resident memory (bytes): Linux's VmHWM, which starts afresh at exec (ru_maxrss does
    not: a spawned worker would report the parent's peak), else ru_maxrss."""
    status = Path("/proc/self/status")
    if status.is_file():
        for line in status.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def anon_rss() -> int:
    """This process's resident anonymous memory (bytes, Linux's RssAnon; 0 elsewhere): RSS without the pages of
    mapped files, i.e. without the session file that the reader maps and that grows with the frames read."""
    status = Path("/proc/self/status")
    lines = status.read_text().splitlines() if status.is_file() else []
    return next((int(line.split()[1]) * 1024 for line in lines if line.startswith("RssAnon:")), 0)


def map_prefix(session: str, frames: int, skip: int = 0) -> dict[str, Any]:
    """Map ``frames`` frames of ``session`` after its first ``skip`` in this process; stage times, memory and map
    size."""
    import itertools

    import numpy as np
    import psutil

    from semcli.config import load_build_map_config
    from semcli.pipeline.report import score
    from semcli.pipeline.run import run_pipeline
    from semcli.pipeline.segment import RecordedSegmenter
    from semcli.session.frames import open_source

    with open_source(session) as source:
        gt = source.ground_truth_grid
        assert gt is not None, f"{session}: no ground-truth grid"
        cfg = load_build_map_config(overrides={"frames": {"max": frames}})
        base = psutil.Process().memory_info().rss
        first: list[int] = []  # anonymous memory after the first frame: kernels loaded, scratch and pool reserved

        def on_frame(*_: object) -> None:
            if not first:
                first.append(anon_rss())

        frame_iter = itertools.islice(source.frames(), skip, None)
        result = run_pipeline(frame_iter, cfg, RecordedSegmenter(), total_frames=len(source) - skip, on_frame=on_frame)
        peak, anon = peak_rss(), anon_rss()
        tiles = result.tiles
        cells = tiles.observed_cells()
        slot, r, c = np.nonzero(tiles.count[: tiles.n_tiles])
        rows, cols = tiles.tiles[slot, 0] * tiles.tile + r, tiles.tiles[slot, 1] * tiles.tile + c
        waste = {t: len(np.unique((rows // t) * (1 << 32) + cols // t)) * t * t / max(cells, 1) for t in TILE_SIZES}
        accuracy, _ = score(result, cfg, result.classes(), gt, source.metadata)
    return {
        "frames": result.frames_read,
        "stages_ns": result.durations_ns[:, 1:].sum(axis=1).tolist(),  # cloud + height + fusion
        "read_ns": result.read_ns.tolist(),
        "base_rss": base,
        "peak_rss": peak,
        "anon_base": first[0],
        "anon": anon,
        "observed_cells": cells,
        "map_cells": tiles.allocated_cells(),
        "pool_bytes": tiles.nbytes,
        "tile": tiles.tile,
        "tile_waste": waste,
        "dropped": result.dropped,
        "accuracy": accuracy.to_dict() if accuracy is not None else None,
        "path_m": float(np.linalg.norm(np.diff(result.trajectory[:, :2], axis=0), axis=1).sum()),
    }


def _fresh(session: str, frames: int, skip: int = 0) -> dict[str, Any]:
    """map_prefix in a new process, so its peak RSS is that of this prefix alone."""
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(map_prefix, session, frames, skip).result()


def _marginal(before: dict[str, Any], after: dict[str, Any]) -> float:
    """Anonymous memory added per observed cell added between two marks (the fixed base cancels)."""
    return (after["anon"] - before["anon"]) / max(after["observed_cells"] - before["observed_cells"], 1)


def measure(session: Path) -> list[str]:
    """The benchmark's lines: per-frame time and memory at each mark of the session."""
    from semcli.session.frames import open_source

    with open_source(session) as source:
        total = len(source)
    whole = _fresh(str(session), total)
    stages, reads = whole["stages_ns"], whole["read_ns"]
    window = max(1, total // 10)
    lines = [f"long walk: {total} frames, {whole['path_m']:.1f} m of path, {WIDTH}x{HEIGHT}, tiles of {whole['tile']}"]
    previous: dict[str, Any] | None = None
    matched: list[tuple[float, float]] = []  # (ms at the mark, ms of the same frames into an empty map)
    for mark in MARKS:
        n = max(1, round(mark * total))
        part = whole if n == total else _fresh(str(session), n)
        span = slice(max(1, n - window), max(n, 2))  # frame 0 compiles the kernels (timing.py leaves it out)
        ms = sum(stages[span]) / len(stages[span]) / 1e6
        read_ms = sum(reads[span]) / len(reads[span]) / 1e6
        control = _fresh(str(session), span.stop - span.start + 1, skip=span.start - 1)["stages_ns"][1:]
        alone_ms = sum(control) / max(len(control), 1) / 1e6  # its first frame is the one before the span
        matched.append((ms, alone_ms))
        per_cell = (part["anon"] - part["anon_base"]) / max(part["observed_cells"], 1)
        lines.append(
            f"  {100 * mark:3.0f}% ({n} frames): map stages {ms:.3f} ms/frame (the same frames into an empty map "
            f"{alone_ms:.3f} ms; reading {read_ms:.2f} ms), "
            f"peak RSS {part['peak_rss'] / 2**20:.0f} MiB (base {part['base_rss'] / 2**20:.0f} MiB; anonymous "
            f"{part['anon'] / 2**20:.0f} MiB, after frame 1 {part['anon_base'] / 2**20:.0f} MiB), "
            f"{part['observed_cells']:,} observed of {part['map_cells']:,} allocated cells, {per_cell:.0f} B "
            f"(anonymous) per observed cell beyond frame 1"
            + (f", {_marginal(previous, part):.0f} B per cell since the last mark" if previous else "")
            + f", map pool {part['pool_bytes'] / max(part['observed_cells'], 1):.0f} B per observed cell"
            f", outside the map {part['dropped']['outside_map']:,} px"
        )
        previous = part
    (first_ms, first_alone), (last_ms, last_alone) = matched[0], matched[-1]
    lines.append(
        f"  100% against 10%: {100 * (last_ms / first_ms - 1):+.1f}% per frame; the frames themselves (each window "
        f"into an empty map) {100 * (last_alone / first_alone - 1):+.1f}%; what the map adds "
        f"{100 * (first_ms / first_alone - 1):+.1f}% at 10% and {100 * (last_ms / last_alone - 1):+.1f}% at 100%"
    )
    ratios = ", ".join(f"{t}: {r:.2f}x" for t, r in whole["tile_waste"].items())
    lines.append(f"  allocated / observed cells of the whole walk by tile size: {ratios}")
    a = whole["accuracy"]
    lines.append(
        f"  accuracy of the whole walk: floor MAE {1e3 * a['floor']['mean_abs_m']:.2f} mm ({a['floor']['cells']:,} "
        f"cells), tread MAE {1e3 * a['tread']['mean_abs_m']:.2f} mm ({a['tread']['cells']:,} cells), semantic "
        f"{100 * a['semantic_accuracy']:.1f}%, coverage of the building {100 * a['coverage']:.1f}%"
    )
    return lines


def test_bench_long_walk(benchmark, tmp_path: Path) -> None:
    from conftest import REPORT_LINES  # benchmarks/conftest.py under pytest (a spawned worker needs no report)

    given = os.environ.get("SEMCLI_WALK_SESSION")
    session = Path(given) if given else render_walk(tmp_path)
    lines = benchmark.pedantic(measure, args=(session,), rounds=1, iterations=1)
    REPORT_LINES.extend(lines)
    assert len(lines) == 4 + len(MARKS) and "ms/frame" in lines[-4]


def main() -> None:
    """Render (or take) a walk, measure it and print the lines."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--session", type=Path, help="an already rendered walk (default: render one)")
    parser.add_argument("--frames", type=int, help="render only the first N frames of the walk (a smoke run)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        session = args.session or render_walk(Path(tmp), args.frames)
        print("\n".join(measure(session)))


if __name__ == "__main__":
    sys.exit(main())
