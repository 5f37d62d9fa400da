"""Atomic checkpoint files holding the full training state, and the RNG capture that makes --resume exact.

Layout: {"model": state_dict, "model_config": dict, "classes": [...], "optimizer", "scheduler", "scaler",
"epoch" (epochs completed), "rng", "train_config", "best_metric", "history"}; the Predictor needs only the first three.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from semcli.atomic import atomic_path
from semcli.errors import InputError, first_line

REQUIRED_KEYS = ("model", "model_config", "classes")
RESUME_KEYS = ("optimizer", "scheduler", "epoch", "rng", "train_config")


def capture_rng() -> dict[str, Any]:
    """The python, numpy and torch (CPU and CUDA) generator states, as plain data and tensors (weights_only-safe)."""
    name, keys, pos, has_gauss, cached = np.random.get_state()
    numpy_state = {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos)}
    numpy_state.update(has_gauss=int(has_gauss), cached=float(cached))
    state: dict[str, Any] = {"python": random.getstate(), "numpy": numpy_state, "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: dict[str, Any]) -> None:
    """Restore the generator states captured by capture_rng."""
    random.setstate(state["python"])
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """torch.save the state atomically (a crash never leaves a truncated checkpoint)."""
    missing = [k for k in REQUIRED_KEYS if k not in state]
    if missing:
        raise ValueError(f"checkpoint state lacks {missing}")
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: Path, *, for_resume: bool = False) -> dict[str, Any]:
    """Load a checkpoint on the CPU; InputError naming the file when it is missing, unreadable or incomplete."""
    if not path.is_file():
        raise InputError(f"{path}: checkpoint not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise InputError(f"{path}: not a readable checkpoint ({first_line(exc)})") from exc
    wanted = REQUIRED_KEYS + (RESUME_KEYS if for_resume else ())
    missing = [k for k in wanted if not isinstance(state, dict) or k not in state]
    if missing:
        raise InputError(f"{path}: checkpoint lacks key(s) {', '.join(missing)}")
    return state


def export_weights(src: Path, dst: Path) -> dict[str, Any]:
    """Write the inference part of a training checkpoint (weights, model config, classes, the epoch and its
    validation record; no optimizer state) to dst atomically; returns it."""
    state = load_checkpoint(src)
    slim = _inference_part(state, (state.get("history") or [{}])[-1])
    save_checkpoint(dst, slim)
    return slim


def _inference_part(state: dict[str, Any], record: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint's weights, model config, classes, epoch and training config, with ``record`` beside them."""
    slim = {k: state[k] for k in REQUIRED_KEYS}
    slim.update(epoch=state.get("epoch"), train_config=state.get("train_config"), record=record)
    return slim


def blend_weights(start: Path, tuned: Path, alpha: float, dst: Path) -> dict[str, Any]:
    """Write the weights (1 - alpha) * start + alpha * tuned (in float64, stored in tuned's dtypes; BatchNorm's
    running statistics blend alike) with tuned's config, classes and epoch to dst atomically; returns it. WiSE-FT: a
    fine-tuned model blended with the weights it was fine-tuned from keeps most of its in-domain gain and more of the
    start's behaviour off the domain. The record names the two (a validation record of tuned would not describe the
    blend); InputError naming the files when they do not blend (blend_mismatch)."""
    if not 0.0 <= alpha <= 1.0:
        raise InputError(f"blend {alpha}: the tuned model's weight must be in [0, 1]")
    a, b = load_checkpoint(start), load_checkpoint(tuned)
    if problem := blend_mismatch(a, b):
        raise InputError(f"{start}, {tuned}: {problem}; only a model and the weights it was trained from blend")
    slim = _inference_part(b, {"blend": {"start": str(start), "tuned": str(tuned), "alpha": alpha}})
    slim["model"] = {
        k: ((1.0 - alpha) * a["model"][k].double() + alpha * v.double()).to(v.dtype) if v.is_floating_point() else v
        for k, v in b["model"].items()
    }
    save_checkpoint(dst, slim)
    return slim


def blend_mismatch(start: dict[str, Any], tuned: dict[str, Any]) -> str | None:
    """Why two checkpoint states cannot blend (model config, classes, or a weight's presence, shape or dtype);
    None when they can."""
    if start["model_config"] != tuned["model_config"]:
        return "different model configs"
    if start["classes"] != tuned["classes"]:
        return "different classes"
    for key in sorted(set(start["model"]) | set(tuned["model"])):
        a, b = start["model"].get(key), tuned["model"].get(key)
        if a is None or b is None:
            return f"weight {key} is missing from the {'start' if a is None else 'tuned model'}"
        if a.shape != b.shape or a.dtype != b.dtype:
            return f"weight {key} differs ({tuple(a.shape)} {a.dtype} against {tuple(b.shape)} {b.dtype})"
    return None
