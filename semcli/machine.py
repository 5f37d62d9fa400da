"""The machine a run ran on, as far as it decides the results' last bits and the timings: the CPU model and the
instruction sets numpy's and torch's kernels dispatch on (two CPUs with different vector units give different
floating-point sums, so renders and training runs are byte-identical only between machines that agree here)."""

from __future__ import annotations

import platform
import sys
from pathlib import Path
from typing import Any


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo, else what the platform module knows."""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text(errors="replace").splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def numpy_simd() -> list[str]:
    """The SIMD targets numpy dispatches its kernels on here (those of its build that this CPU supports)."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    return [t for t in __cpu_dispatch__ if __cpu_features__.get(t, False)]


def torch_cpu_capability() -> str | None:
    """The vector instruction set torch's CPU kernels use ("AVX512", "AVX2", ...), or None when torch is not
    loaded (importing it only to ask costs seconds)."""
    torch = sys.modules.get("torch")
    return None if torch is None else str(torch.backends.cpu.get_cpu_capability())


def vector_units() -> dict[str, Any]:
    """The CPU and the instruction sets in use, the part of a run's machine record (environment.json,
    timing.json) that says whether another machine's run can match it bit for bit."""
    return {"cpu": cpu_model(), "numpy_simd": numpy_simd(), "torch_cpu_capability": torch_cpu_capability()}
