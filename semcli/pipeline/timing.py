"""Per-stage timing of a mapping run, reported like the paper's Table II (mean ± std ms per frame, rate in Hz).

The runner stores one row of nanosecond durations per frame (one column per stage); the statistics and the
machine description that makes the numbers comparable are computed here. The first frame is reported apart and
left out of the statistics (it pays for numba compilation or cache loading and first-touch allocations), unless
it is the only one.
"""

from __future__ import annotations

import os
import platform
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np
from rich.table import Table

from semcli.machine import vector_units

STAGES: tuple[str, ...] = ("segmentation", "cloud", "height", "fusion")
"""Stage keys in pipeline order (the columns of the runner's duration array)."""

STAGE_LABELS: dict[str, str] = {
    "segmentation": "Segmentation",
    "cloud": "Semantic point cloud",
    "height": "Height computation",
    "fusion": "Fusion",
    "total": "Total",
    "read": "Reading + decoding",
}


@dataclass(frozen=True)
class StageStats:
    """Mean and sample standard deviation of one stage's per-frame wall time, in milliseconds."""

    name: str
    mean_ms: float
    std_ms: float


@dataclass(frozen=True)
class TimingReport:
    """Per-stage statistics, the per-frame total and the resulting update rate."""

    frames: int
    """Frames the statistics cover (after the warm-up frames)."""
    stages: tuple[StageStats, ...]
    total: StageStats
    rate_hz: float
    machine: dict[str, Any]
    warmup_frames: int = 0
    warmup_ms: tuple[float, ...] = ()
    """Total time of each warm-up frame."""
    read: StageStats | None = None
    """Reading and decoding a frame from the recording: outside the stages and the total, like the paper's table."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (timing.json)."""
        return {
            "frames": self.frames,
            "unit": "ms per frame (mean, sample std)",
            "stages": {s.name: {"mean_ms": s.mean_ms, "std_ms": s.std_ms} for s in self.stages},
            "total": {"mean_ms": self.total.mean_ms, "std_ms": self.total.std_ms},
            "rate_hz": self.rate_hz,
            "read": None if self.read is None else {"mean_ms": self.read.mean_ms, "std_ms": self.read.std_ms},
            "warmup_frames_excluded": self.warmup_frames,
            "warmup_total_ms": list(self.warmup_ms),
            "machine": self.machine,
        }


def _stats(name: str, ns: np.ndarray) -> StageStats:
    ms = ns.astype(np.float64) / 1e6
    if ms.size == 0:
        return StageStats(name, float("nan"), float("nan"))
    std = float(ms.std(ddof=1)) if ms.size > 1 else 0.0
    return StageStats(name, float(ms.mean()), std)


def summarize(
    durations_ns: np.ndarray,
    machine: dict[str, Any],
    stages: tuple[str, ...] = STAGES,
    warmup: int = 1,
    read_ns: np.ndarray | None = None,
) -> TimingReport:
    """Statistics of a (frames, stages) array of per-frame stage durations in ns (total = row sums), leaving out
    the first ``warmup`` frames when more frames than that were timed; ``read_ns`` (frames,) is reported apart."""
    ns = np.asarray(durations_ns, dtype=np.int64).reshape(-1, len(stages))
    skip = warmup if ns.shape[0] > warmup else 0
    warm, ns = ns[:skip], ns[skip:]
    total = _stats("total", ns.sum(axis=1))
    rate = 1000.0 / total.mean_ms if ns.shape[0] and total.mean_ms > 0 else float("nan")
    per_stage = tuple(_stats(name, ns[:, k]) for k, name in enumerate(stages))
    warm_ms = tuple(float(t) / 1e6 for t in warm.sum(axis=1))
    read = None if read_ns is None else _stats("read", np.asarray(read_ns, np.int64)[skip:])
    return TimingReport(int(ns.shape[0]), per_stage, total, rate, machine, skip, warm_ms, read)


def machine_info() -> dict[str, Any]:
    """The machine and thread settings a run was timed on: CPU, cores, numba/torch threads, GPU in use."""
    import numba
    import psutil

    torch = sys.modules.get("torch")  # only a model segmenter loads torch; importing it here would cost seconds
    gpu = "none"
    if torch is not None and torch.cuda.is_available():
        gpu = torch.cuda.get_device_name(0)
    return {
        **vector_units(),
        "physical_cores": psutil.cpu_count(logical=False),
        "logical_cpus": os.cpu_count(),
        "cpus_available": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "numba_threads": numba.get_num_threads(),
        "numba_threading_layer": os.environ.get("NUMBA_THREADING_LAYER", "default"),
        "torch_threads": torch.get_num_threads() if torch is not None else None,
        "gpu": gpu,
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


def timing_table(report: TimingReport) -> Table:
    """A rich table of the report: one row per stage, the total and the update rate."""
    warm = f", after {report.warmup_frames} warm-up frame" if report.warmup_frames else ""
    table = Table(title=f"Timing over {report.frames} frames{warm} (ms per frame)", title_justify="left")
    table.add_column("Stage")
    table.add_column("Mean ± std [ms]", justify="right")
    for s in (*report.stages, report.total):
        table.add_row(STAGE_LABELS.get(s.name, s.name), f"{s.mean_ms:.2f} ± {s.std_ms:.2f}")
    table.add_row("Update rate", f"{report.rate_hz:.1f} Hz")
    if report.read is not None:
        table.add_row("(reading + decoding, not in total)", f"{report.read.mean_ms:.2f} ± {report.read.std_ms:.2f}")
    m = report.machine
    threads = f"numba {m.get('numba_threads')}, torch {m.get('torch_threads') or '-'}"
    table.caption = f"{m.get('cpu')} ({m.get('cpus_available')} CPUs available, {threads}); GPU: {m.get('gpu')}"
    return table
