"""Data-parallel training: `torchrun --nproc-per-node 2 -m semcli train` (gloo on CPU) on a tiny model and data set."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

from seg_shapes import write_split, write_tiny_model_config

from semcli.segmentation.checkpoint import load_checkpoint

N_TRAIN, BATCH, WORLD = 10, 2, 2


def test_two_process_ddp_training(tmp_path: Path) -> None:
    data = tmp_path / "data"
    write_split(data, "train", N_TRAIN, seed=21)
    write_split(data, "val", 2, seed=22)
    model = write_tiny_model_config(tmp_path / "tiny.yaml")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={WORLD}", "-m", "semcli"]
    cmd += ["train", "--data", str(data), "--model-config", str(model), "--out", str(out), "--epochs", "2"]
    cmd += ["--batch-size", str(BATCH), "--threads", "1", "--seed", "3"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_THREADING_LAYER": "omp"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    state = load_checkpoint(out / "last.pt", for_resume=True)
    history = state["history"]
    assert [h["epoch"] for h in history] == [1, 2]
    # each rank sees half the images per epoch: ceil(ceil(10 / 2) / 2) = 3 iterations, not the single-process 5
    assert {h["world_size"] for h in history} == {WORLD}
    assert {h["iters"] for h in history} == {math.ceil(math.ceil(N_TRAIN / WORLD) / BATCH)}
    assert len(state["iter_losses"]) == 2 * 3
    assert all(math.isfinite(v) for h in history for v in h["losses"].values())
    assert "mask_map" in history[-1]["val"]
    assert sorted(p.name for p in out.glob("*.pt")) == ["best.pt", "last.pt"]
