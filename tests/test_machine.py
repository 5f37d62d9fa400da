"""The machine description against the kernel's own account of the CPU (/proc/cpuinfo) and torch's."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from semcli.machine import cpu_model, numpy_simd, torch_cpu_capability

CPUINFO = Path("/proc/cpuinfo")
# The CPU flag each of numpy's x86 dispatch targets needs at least (the target's defining instruction set).
NEEDS = {
    "X86_V3": "avx2",
    "X86_V4": "avx512f",
    "AVX512_SKX": "avx512bw",
    "AVX512_ICL": "avx512_vbmi2",
    "AVX512_SPR": "avx512_fp16",
}


def _flags() -> set[str]:
    for line in CPUINFO.read_text().splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


@pytest.mark.skipif(not CPUINFO.is_file(), reason="needs /proc/cpuinfo")
def test_cpu_model_and_simd_targets_agree_with_proc_cpuinfo() -> None:
    models = [ln.split(":", 1)[1].strip() for ln in CPUINFO.read_text().splitlines() if ln.startswith("model name")]
    assert not models or cpu_model() == models[0]
    flags, targets = _flags(), numpy_simd()
    for target in targets:
        if target in NEEDS:
            assert NEEDS[target] in flags, target
    if {"avx2", "fma", "bmi2", "f16c", "movbe"} <= flags:  # and this CPU's x86-64-v3 kernels are the ones used
        assert "X86_V3" in targets


def test_torch_capability_only_where_torch_is_loaded() -> None:
    import torch

    assert torch_cpu_capability() == torch.backends.cpu.get_cpu_capability()
    with pytest.MonkeyPatch.context() as mp:
        mp.delitem(sys.modules, "torch")
        assert torch_cpu_capability() is None
