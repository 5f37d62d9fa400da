"""Data-parallel training: `torchrun --nproc-per-node 2 -m semcli train` (gloo on CPU) on a tiny model and data set."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import torch
from seg_shapes import write_split, write_tiny_model_config

from semcli.classes import SEGMENTATION_CLASSES
from semcli.segmentation.checkpoint import load_checkpoint, save_checkpoint
from semcli.segmentation.config import load_model_config
from semcli.segmentation.trainer import with_semantic_head
from semcli.segmentation.yolact import build_model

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


def test_two_process_ddp_training_of_the_dense_path(tmp_path: Path) -> None:
    """--trainable dense under DDP: every trainable weight must get a gradient on each rank (P6/P7, which the dense
    head does not read, stay frozen), else DDP's reducer fails on the second step."""
    data = tmp_path / "data"
    write_split(data, "train", N_TRAIN, seed=21)
    cfg = with_semantic_head(load_model_config(write_tiny_model_config(tmp_path / "tiny.yaml")), 1)
    classes = list(SEGMENTATION_CLASSES)
    start = {"model": build_model(cfg, len(classes)).state_dict(), "model_config": cfg.model_dump(), "classes": classes}
    save_checkpoint(tmp_path / "start.pt", start)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={WORLD}", "-m", "semcli"]
    cmd += ["train", "--data", str(data), "--from", str(tmp_path / "start.pt"), "--trainable", "dense", "--mirror"]
    cmd += ["--no-augment", "--out", str(out), "--epochs", "1", "--batch-size", str(BATCH), "--threads", "1"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_THREADING_LAYER": "omp"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    state = load_checkpoint(out / "last.pt", for_resume=True)
    assert len(state["iter_losses"]) == math.ceil(math.ceil(N_TRAIN / WORLD) / BATCH) >= 2
    for name, tensor in start["model"].items():  # P6/P7 and the instance branch as they were
        if name.startswith(("fpn.down.", "head.", "protonet.")):
            assert torch.equal(state["model"][name], tensor), name
