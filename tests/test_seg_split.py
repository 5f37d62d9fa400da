"""split.py: seeded, scene-grouped splits with exact sizes, a manifest of SHA-256 hashes, and the leakage check."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest
from seg_shapes import write_split

from semcli.classes import SEGMENTATION_CLASSES
from semcli.errors import InputError
from semcli.segmentation.data import CocoSegmentation
from semcli.segmentation.split import assign_splits, check_leakage, manifest_of, split_dataset

SIZES = {"train": 10, "val": 4, "test": 4}


def test_assign_splits_sizes_seed_and_groups() -> None:
    keys = [f"k{i}" for i in range(30)]
    groups = [f"scene{i // 3}" for i in range(30)]  # 10 scenes of 3 views
    sizes = {"train": 12, "val": 6, "test": 6}
    a = assign_splits(keys, groups, sizes, seed=3)
    assert a == assign_splits(keys, groups, sizes, seed=3)
    assert a != assign_splits(keys, groups, sizes, seed=4)
    assert {k: len(v) for k, v in a.items()} == sizes
    every = [k for v in a.values() for k in v]
    assert len(every) == len(set(every))
    scene_of = dict(zip(keys, groups, strict=True))
    for name, members in a.items():
        for other, other_members in a.items():
            if name != other:
                assert not {scene_of[k] for k in members} & {scene_of[k] for k in other_members}
    with pytest.raises(InputError, match="need 31"):
        assign_splits(keys, groups, {"train": 31}, seed=0)


def test_split_dataset_writes_readable_splits_and_manifest(tmp_path: Path) -> None:
    pool = tmp_path / "pool"
    scenes = [f"s{i // 2}" for i in range(24)]
    coco = write_split(pool, "all", 24, seed=2, scenes=scenes)
    out = tmp_path / "split"
    manifest = split_dataset(pool / "annotations" / "instances_all.json", pool / "all", out, SIZES, seed=1)
    assert json.loads((out / "split_manifest.json").read_text()) == manifest
    assert check_leakage(manifest) == []
    seen_ids = set()
    for name, size in SIZES.items():
        ds = CocoSegmentation(out, name, SEGMENTATION_CLASSES, input_size=64)
        assert len(ds) == size
        seen_ids |= set(ds.image_ids)
        ds[0]  # the images resolve from the split's annotation file
        for entry in manifest["splits"][name]:
            digest = hashlib.sha256((out / entry["file_name"]).read_bytes()).hexdigest()
            assert entry["sha256"] == digest
    assert len(seen_ids) == sum(SIZES.values()) and seen_ids <= {i["id"] for i in coco["images"]}
    n_ann = sum(
        len(json.loads((out / "annotations" / f"instances_{n}.json").read_text())["annotations"]) for n in SIZES
    )
    chosen_anns = [a for a in coco["annotations"] if a["image_id"] in seen_ids]
    assert n_ann == len(chosen_anns)


def test_leakage_check_finds_shared_images_and_scenes(tmp_path: Path) -> None:
    write_split(tmp_path, "train", 4, seed=1, scenes=["a", "b", "c", "d"])
    write_split(tmp_path, "val", 3, seed=2, scenes=["e", "f", "a"])
    problems = check_leakage(manifest_of(tmp_path))
    assert problems == ["scene_id a is in splits train, val"]
    train_img = sorted((tmp_path / "train").glob("*.png"))[1]
    val_img = sorted((tmp_path / "val").glob("*.png"))[0]
    shutil.copyfile(train_img, val_img)
    problems = check_leakage(manifest_of(tmp_path))
    digest = hashlib.sha256(train_img.read_bytes()).hexdigest()
    assert f"sha256 {digest} is in splits train, val" in problems and len(problems) == 2
