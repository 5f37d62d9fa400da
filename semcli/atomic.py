"""Outputs that appear complete or not at all, in output folders that are created on demand.

A file standing where an output folder should go (or a folder that cannot be created) is a one-line
InputError naming the path, not an OSError traceback.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from semcli.errors import InputError


def output_folder(path: Path, *, create: bool = True) -> Path:
    """The folder ``path``, created with its parents (``create``); a file in its way, or a folder that cannot
    be created, is an InputError. ``create=False`` only checks, so a command can fail before its work."""
    for part in (path, *path.parents):
        if part.exists() and not part.is_dir():
            raise InputError(f"{part}: is a file, not a folder (in the way of the output folder {path})")
    if create:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{path}: cannot create the output folder ({exc.strerror})") from exc
    return path


@contextmanager
def atomic_path(target: Path) -> Iterator[Path]:
    """A temporary path beside ``target`` that replaces it when the block succeeds (removed if it fails)."""
    output_folder(target.parent)
    tmp = target.with_name(f".{target.stem}.partial{target.suffix}")
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def write_atomically(target: Path, data: bytes) -> None:
    """Write ``data`` to ``target`` through a temporary file beside it, so no reader sees half a file."""
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


def write_json(path: Path, data: Any) -> None:
    """Pretty JSON, written atomically (non-finite floats become null)."""
    text = json.dumps(json_safe(data), indent=2, default=str)
    write_atomically(path, (text + "\n").encode())


def json_safe(v: Any) -> Any:
    """The same data with numpy scalars as Python numbers and non-finite floats as None (valid JSON)."""
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [json_safe(x) for x in v]
    if isinstance(v, float | np.floating):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v
