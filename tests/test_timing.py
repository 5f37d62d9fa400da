"""Timing report: statistics against a direct numpy computation, machine description, table and JSON forms."""

from __future__ import annotations

import json
import os
import sys
import types

import numba
import numpy as np
import pytest
from rich.console import Console

from semcli.pipeline.timing import STAGES, machine_info, summarize, timing_table


def test_statistics_match_numpy() -> None:
    rng = np.random.default_rng(3)
    ns = rng.integers(1_000_000, 40_000_000, size=(25, len(STAGES)))
    report = summarize(ns, machine={}, warmup=0)
    ms = ns / 1e6
    for k, stage in enumerate(report.stages):
        assert stage.name == STAGES[k]
        assert np.isclose(stage.mean_ms, np.mean(ms[:, k]))
        assert np.isclose(stage.std_ms, np.std(ms[:, k], ddof=1))
    total = ms.sum(axis=1)
    assert np.isclose(report.total.mean_ms, total.mean())
    assert np.isclose(report.total.std_ms, np.std(total, ddof=1))
    assert np.isclose(report.rate_hz, 1000.0 / total.mean())
    assert report.frames == 25


def test_first_frame_is_reported_apart() -> None:
    ns = np.full((5, len(STAGES)), 1_000_000)
    ns[0] = 500_000_000  # numba compilation in the first frame
    report = summarize(ns, machine={})
    assert report.frames == 4 and report.warmup_frames == 1
    assert report.total.mean_ms == 4.0 and report.total.std_ms == 0.0
    assert report.warmup_ms == (2000.0,)
    assert report.to_dict()["warmup_total_ms"] == [2000.0]
    assert report.read is None


def test_reading_is_reported_apart_from_the_total() -> None:
    ns = np.full((3, len(STAGES)), 1_000_000)
    report = summarize(ns, machine={}, warmup=0, read_ns=np.array([2_000_000, 4_000_000, 6_000_000]))
    assert report.read is not None
    assert report.read.mean_ms == 4.0 and report.read.std_ms == pytest.approx(2.0)
    assert report.total.mean_ms == 4.0  # the four stages only


def test_constant_durations_and_single_frame() -> None:
    report = summarize(np.full((4, len(STAGES)), 2_500_000), machine={}, warmup=0)
    assert [s.mean_ms for s in report.stages] == [2.5] * len(STAGES)
    assert report.total.std_ms == 0.0
    assert np.isclose(report.rate_hz, 100.0)
    one = summarize(np.array([[1_000_000, 2_000_000, 3_000_000, 4_000_000]]), machine={})
    assert one.total.mean_ms == 10.0 and one.total.std_ms == 0.0
    empty = summarize(np.zeros((0, len(STAGES)), np.int64), machine={}, warmup=0)
    assert empty.frames == 0 and np.isnan(empty.rate_hz)


def test_machine_names_the_gpu_of_a_loaded_torch_and_none_without() -> None:
    """The GPU and torch threads come from torch only where it is loaded (a stand-in module here)."""
    cuda = types.SimpleNamespace(is_available=lambda: True, get_device_name=lambda i: f"Fake GPU {i}")
    backends = types.SimpleNamespace(cpu=types.SimpleNamespace(get_cpu_capability=lambda: "AVX2"))
    fake = types.SimpleNamespace(cuda=cuda, backends=backends, get_num_threads=lambda: 7)
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(sys.modules, "torch", fake)
        m = machine_info()
        assert (m["gpu"], m["torch_threads"], m["torch_cpu_capability"]) == ("Fake GPU 0", 7, "AVX2")
        mp.setattr(cuda, "is_available", lambda: False)
        assert machine_info()["gpu"] == "none"
        mp.delitem(sys.modules, "torch")
        m = machine_info()
        assert (m["gpu"], m["torch_threads"], m["torch_cpu_capability"]) == ("none", None, None)
    assert m["logical_cpus"] == os.cpu_count() and m["numba_threads"] == numba.get_num_threads()


def test_machine_named_and_report_serialises() -> None:
    m = machine_info()
    assert m["cpu"] and m["logical_cpus"] >= 1 and m["numba_threads"] >= 1
    report = summarize(np.full((3, len(STAGES)), 1_000_000), machine=m, warmup=0)
    data = json.loads(json.dumps(report.to_dict()))
    assert set(data["stages"]) == set(STAGES)
    assert data["machine"]["cpu"] == m["cpu"]
    console = Console(record=True, width=120)
    console.print(timing_table(report))
    text = console.export_text()
    for label in ("Segmentation", "Semantic point cloud", "Height computation", "Fusion", "Total", "Hz"):
        assert label in text
    assert "1.00 ± 0.00" in text and "4.00 ± 0.00" in text and "250.0 Hz" in text
