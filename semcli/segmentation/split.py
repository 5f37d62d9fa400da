"""The split manifest of a COCO-format data set (image SHA-256 hashes and scene ids per split) and the leakage
check on it: no scene (the image record's scene_id, where present) and no byte-identical image in two splits, so
training never tests on a view of a scene it trained on; with further data sets joined to the train split, none
of their training images is byte-identical to one of the main set's other splits (scene ids are per data set).
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from semcli.errors import InputError
from semcli.segmentation.data import available_splits, image_path, load_coco, split_files


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def image_entries(data_dir: Path, split: str) -> list[dict[str, Any]]:
    """Manifest entries (file_name, sha256, scene_id) of the images of one split of a COCO-format data set."""
    files = split_files(data_dir, split)
    coco = load_coco(files.annotations)
    entries = []
    for info in sorted(coco.dataset["images"], key=lambda i: i["id"]):
        path = image_path(files, info["file_name"])
        if not path.is_file():
            raise InputError(f"{files.annotations}: image '{info['file_name']}' not found at {path}")
        entries.append({"file_name": info["file_name"], "sha256": sha256_file(path), "scene_id": info.get("scene_id")})
    return entries


def manifest_of(data_dir: Path, seed: int | None = None) -> dict[str, Any]:
    """The manifest of the splits a data set already has (every annotations/instances_*.json)."""
    splits = {name: image_entries(data_dir, name) for name in available_splits(data_dir)}
    if not splits:
        raise InputError(f"{data_dir}: no annotations/instances_*.json")
    return {"data": str(data_dir), "seed": seed, "splits": splits}


def check_leakage(manifest: Mapping[str, Any]) -> list[str]:
    """Problems of a manifest: an image hash or a scene id that occurs in more than one split (empty when clean)."""
    problems = []
    for field in ("sha256", "scene_id"):
        seen: dict[Any, set[str]] = {}
        for split, entries in manifest["splits"].items():
            for entry in entries:
                if entry.get(field) is not None:
                    seen.setdefault(entry[field], set()).add(split)
        for value, where in sorted(seen.items(), key=lambda kv: str(kv[0])):
            if len(where) > 1:
                problems.append(f"{field} {value} is in splits {', '.join(sorted(where))}")
    return problems


def check_joined_leakage(main: Mapping[str, Any], extra: Mapping[str, Any], train_split: str) -> list[str]:
    """Problems of a data set whose ``train_split`` joins ``main``'s: its own leakage, and each of its training
    images that is byte-identical to an image of one of ``main``'s other splits (what the run evaluates on)."""
    problems = check_leakage(extra)
    held_out = {
        entry["sha256"]: split for split, entries in main["splits"].items() if split != train_split for entry in entries
    }
    for entry in extra["splits"].get(train_split, []):
        split = held_out.get(entry["sha256"])
        if split is not None:
            problems.append(
                f"{extra['data']}: {train_split} image {entry['file_name']} is also in {main['data']} split {split}"
            )
    return problems
