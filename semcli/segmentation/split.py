"""Seeded train/val/test splits recorded as a manifest of image SHA-256 hashes, and the leakage check on it.

Images of one scene (the image record's scene_id, where present) always land in the same split, so a split never
tests on a view of a scene it trained on; the check also catches byte-identical images in two splits.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from semcli.atomic import write_json
from semcli.errors import InputError
from semcli.segmentation.data import available_splits, image_path, load_coco, split_files

DEFAULT_SIZES: dict[str, int] = {"train": 500, "val": 150, "test": 150}


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def assign_splits(
    keys: Sequence[str], groups: Sequence[str | None], sizes: Mapping[str, int], seed: int
) -> dict[str, list[str]]:
    """Split keys into named parts of the given sizes, shuffled by seed; keys sharing a group go to one part.

    Groups are dealt whole in shuffled order to the first part that still has room (so a part can stay short when
    groups do not pack exactly); an ungrouped key is its own group. InputError when the sizes exceed the keys.
    """
    if sum(sizes.values()) > len(keys):
        raise InputError(f"split sizes {dict(sizes)} need {sum(sizes.values())} images, the data set has {len(keys)}")
    members: dict[str, list[str]] = {}
    for key, group in zip(keys, groups, strict=True):
        members.setdefault(group if group is not None else f"\0{key}", []).append(key)
    order = np.random.default_rng(seed).permutation(len(members))
    names = list(members)
    parts: dict[str, list[str]] = {name: [] for name in sizes}
    for i in order:
        group = members[names[i]]
        room = [p for p in sizes if len(parts[p]) + len(group) <= sizes[p]]
        if room:
            parts[room[0]].extend(group)
    return {name: sorted(items) for name, items in parts.items()}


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


def split_dataset(
    ann_file: Path, image_dir: Path, out_dir: Path, sizes: Mapping[str, int] = DEFAULT_SIZES, seed: int = 0
) -> dict[str, Any]:
    """Split one COCO annotation file into out_dir/annotations/instances_{name}.json (images stay where they are,
    file names made relative to out_dir) and write out_dir/split_manifest.json; returns the manifest."""
    coco = load_coco(ann_file)
    images = sorted(coco.dataset["images"], key=lambda i: i["id"])
    hashes = {}
    for info in images:
        path = image_dir / info["file_name"]
        if not path.is_file():
            raise InputError(f"{ann_file}: image '{info['file_name']}' not found at {path}")
        hashes[info["id"]] = sha256_file(path)
    keys = [str(info["id"]) for info in images]
    parts = assign_splits(keys, [info.get("scene_id") for info in images], sizes, seed)
    by_id = {str(info["id"]): info for info in images}
    manifest: dict[str, Any] = {"data": str(out_dir), "seed": seed, "splits": {}}
    for name, ids in parts.items():
        chosen = [by_id[i] for i in ids]
        rel = [{**info, "file_name": os.path.relpath(image_dir / info["file_name"], out_dir)} for info in chosen]
        wanted = {info["id"] for info in chosen}
        payload = {
            "images": rel,
            "annotations": [a for a in coco.dataset["annotations"] if a["image_id"] in wanted],
            "categories": coco.dataset["categories"],
        }
        write_json(out_dir / "annotations" / f"instances_{name}.json", payload)
        manifest["splits"][name] = [
            {"file_name": r["file_name"], "sha256": hashes[info["id"]], "scene_id": info.get("scene_id")}
            for r, info in zip(rel, chosen, strict=True)
        ]
    write_json(out_dir / "split_manifest.json", manifest)
    return manifest
