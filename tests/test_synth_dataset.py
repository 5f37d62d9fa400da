"""The synthetic COCO data set loads in pycocotools, its masks match the annotations, splits share nothing."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from pycocotools.coco import COCO

from semcli.synth.dataset import DatasetSpec, write_dataset

SPEC = DatasetSpec(seed=5, split=(4, 2, 2), images_per_scene=2, width=160, height=90)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("coco")
    assert write_dataset(root, SPEC) == {"train": 4, "val": 2, "test": 2}
    return root


def _coco(root: Path, split: str) -> COCO:
    return COCO(str(root / "annotations" / f"instances_{split}.json"))


def test_loads_in_pycocotools_with_the_four_categories(dataset: Path) -> None:
    for split, n in zip(("train", "val", "test"), SPEC.split, strict=True):
        coco = _coco(dataset, split)
        assert {c["id"]: c["name"] for c in coco.loadCats(coco.getCatIds())} == {
            1: "ground",
            2: "stairs",
            3: "person",
            4: "door",
        }
        assert len(coco.getImgIds()) == n
        for img in coco.loadImgs(coco.getImgIds()):
            with Image.open(dataset / split / img["file_name"]) as im:
                assert im.format == "JPEG" and im.size == (img["width"], img["height"])


def test_decoded_mask_areas_and_boxes_match_the_annotations(dataset: Path) -> None:
    coco = _coco(dataset, "train")
    anns = coco.loadAnns(coco.getAnnIds())
    assert {a["category_id"] for a in anns} >= {1, 2}
    for ann in anns:
        mask = coco.annToMask(ann)
        assert mask.shape == (SPEC.height, SPEC.width)
        assert int(mask.sum()) == ann["area"]
        rows, cols = np.nonzero(mask)
        x, y, w, h = ann["bbox"]
        assert (x, y, w, h) == (cols.min(), rows.min(), cols.max() - cols.min() + 1, rows.max() - rows.min() + 1)
        assert ann["iscrowd"] == 0


def test_instances_of_one_image_do_not_overlap(dataset: Path) -> None:
    coco = _coco(dataset, "val")
    for img_id in coco.getImgIds():
        total = sum(coco.annToMask(a).astype(int) for a in coco.loadAnns(coco.getAnnIds(imgIds=[img_id])))
        assert np.max(total) <= 1


def test_splits_share_no_image_and_no_scene(dataset: Path) -> None:
    scenes, digests = {}, {}
    for split in ("train", "val", "test"):
        imgs = _coco(dataset, split).dataset["images"]
        scenes[split] = {i["scene_id"] for i in imgs}
        digests[split] = {hashlib.sha256((dataset / split / i["file_name"]).read_bytes()).hexdigest() for i in imgs}
    assert not scenes["train"] & scenes["val"] and not scenes["train"] & scenes["test"]
    assert not scenes["val"] & scenes["test"]
    assert len(scenes["train"]) == 2
    all_digests = [d for s in digests.values() for d in s]
    assert len(set(all_digests)) == sum(SPEC.split)


def test_same_seed_same_files(dataset: Path, tmp_path: Path) -> None:
    spec = DatasetSpec(seed=5, split=(2, 0, 0), images_per_scene=2, width=160, height=90)
    write_dataset(tmp_path, spec)
    assert (tmp_path / "train" / "00000_00.jpg").read_bytes() == (dataset / "train" / "00000_00.jpg").read_bytes()
    assert (tmp_path / "train" / "00000_01.jpg").read_bytes() == (dataset / "train" / "00000_01.jpg").read_bytes()
