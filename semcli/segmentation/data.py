"""COCO-format instance-segmentation data sets (polygons and RLE via pycocotools) as training/eval samples.

Two layouts are read: DIR/annotations/instances_{split}.json with images in DIR/{split}/ (the synthetic sets) and
the COCO 2017 one, DIR/annotations/instances_{split}2017.json with DIR/{split}2017/. Categories are matched to the
model's class list by name, so COCO's "person" becomes our "person"; other categories are ignored. The synthetic
sets also hold each image's depth (DIR/depth/{split}/{stem}.png, 16-bit millimetres), the input of a depth-aware
semantic head; a set without that folder (COCO) gives unknown depth.
"""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from torch.utils.data import ConcatDataset, Dataset

from semcli.errors import InputError
from semcli.geometry import CameraIntrinsics
from semcli.segmentation.augment import Sample, augment, corrupt_depth, corrupt_up, flip_left_right, resize
from semcli.segmentation.layout import PINHOLE_FIELD, UP_FIELD, depth_file, depth_folder
from semcli.segmentation.preprocess import MEAN, depth_grid, depth_grid_size, depth_input, to_tensor
from semcli.session.folders import load_depth_mm


@dataclass(frozen=True)
class SplitFiles:
    """Where one split of a data set lives."""

    annotations: Path
    images: Path


def split_files(data_dir: Path, split: str) -> SplitFiles:
    """Find a split's annotation file and image folder in either supported layout; InputError naming what is missing."""
    for suffix in ("", "2017"):
        ann = data_dir / "annotations" / f"instances_{split}{suffix}.json"
        if ann.is_file():
            return SplitFiles(ann, data_dir / f"{split}{suffix}")
    present = ", ".join(available_splits(data_dir)) or "none"
    raise InputError(
        f"{data_dir}: no annotations/instances_{split}.json or annotations/instances_{split}2017.json "
        f"(splits here: {present})"
    )


def available_splits(data_dir: Path) -> list[str]:
    """The split names that have an annotation file under data_dir/annotations."""
    names = [p.stem.removeprefix("instances_") for p in sorted((data_dir / "annotations").glob("instances_*.json"))]
    return [n.removesuffix("2017") for n in names]


def default_eval_split(data_dir: Path) -> str:
    """The split `eval` scores when none is named: test where the data set has one, else val (COCO 2017 has none)."""
    return "test" if "test" in available_splits(data_dir) else "val"


def _record_id(record: Any, index: int) -> str:
    """How an error names a record: its id, else its position in the list."""
    return f"{record['id']}" if isinstance(record, dict) and "id" in record else f"#{index} (no id)"


def _check_records(ann_file: Path, dataset: dict[str, Any]) -> None:
    """InputError naming the file and the record when an image or annotation lacks a key the index needs."""
    needed = {"images": ("id", "file_name", "height", "width"), "annotations": ("id", "image_id", "category_id")}
    needed["categories"] = ("id", "name")
    for key, fields in needed.items():
        for index, record in enumerate(dataset[key]):
            missing = [f for f in fields if not isinstance(record, dict) or f not in record]
            if missing:
                what = key.removesuffix("s").replace("categorie", "category")
                raise InputError(f"{ann_file}: {what} {_record_id(record, index)} has no '{missing[0]}'")


def load_coco(ann_file: Path) -> COCO:
    """Read a COCO annotation file quietly; InputError naming the file on bad JSON or structure."""
    try:
        dataset = json.loads(ann_file.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{ann_file}: not a readable COCO JSON file ({exc})") from exc
    for key in ("images", "annotations", "categories"):
        if not isinstance(dataset.get(key), list):
            raise InputError(f"{ann_file}: key '{key}' missing or not a list")
    _check_records(ann_file, dataset)
    coco = COCO()
    coco.dataset = dataset
    with contextlib.redirect_stdout(io.StringIO()):
        coco.createIndex()
    return coco


def category_names(coco: COCO) -> list[str]:
    """Category names in category-id order (the class list a model trained on this data set uses)."""
    return [c["name"] for c in sorted(coco.dataset["categories"], key=lambda c: c["id"])]


def category_to_label(coco: COCO, classes: Sequence[str]) -> dict[int, int]:
    """Map COCO category ids to indices into classes by (case-insensitive) name; unmatched categories are absent."""
    index = {name.lower(): i for i, name in enumerate(classes)}
    return {c["id"]: index[c["name"].lower()] for c in coco.dataset["categories"] if c["name"].lower() in index}


def valid_polygons(segmentation: list[Any]) -> list[list[float]]:
    """The polygons of a COCO polygon segmentation that have at least three points."""
    return [list(map(float, p)) for p in segmentation if isinstance(p, list) and len(p) >= 6 and len(p) % 2 == 0]


def annotation_mask(segmentation: Any, height: int, width: int) -> np.ndarray:
    """Rasterise a COCO segmentation (polygons, uncompressed or compressed RLE) to an (H,W) uint8 mask."""
    if isinstance(segmentation, list):
        polys = valid_polygons(segmentation)
        if not polys:
            return np.zeros((height, width), dtype=np.uint8)
        rle = mask_utils.merge(mask_utils.frPyObjects(polys, height, width))
    elif isinstance(segmentation, dict) and isinstance(segmentation.get("counts"), list):
        rle = mask_utils.frPyObjects(segmentation, height, width)
    elif isinstance(segmentation, dict):
        rle = dict(segmentation)
        if isinstance(rle["counts"], str):
            rle["counts"] = rle["counts"].encode()
    else:
        return np.zeros((height, width), dtype=np.uint8)
    return np.ascontiguousarray(mask_utils.decode(rle), dtype=np.uint8)


def image_path(files: SplitFiles, file_name: str) -> Path:
    """Resolve an image record's file_name against the split's image folder (or the data-set root)."""
    direct = files.images / file_name
    if direct.is_file():
        return direct
    root_relative = files.annotations.parent.parent / file_name
    return root_relative if root_relative.is_file() else direct


def _sees_gravity(record: dict[str, Any]) -> bool:
    """True when an image record holds an up vector (3 numbers) and a pinhole (4), the gravity inputs' fields."""
    fields = record.get(UP_FIELD), record.get(PINHOLE_FIELD)
    return all(
        isinstance(f, list) and len(f) == n and all(isinstance(c, int | float) for c in f)
        for f, n in zip(fields, (3, 4), strict=True)
    )


class CocoSegmentation(Dataset):
    """One split of a COCO-format data set as (image tensor, target, meta) at the square network input size.

    target is dict(boxes (N,4) x1y1x2y2 normalised, labels (N,) int64 class index, masks (N,S,S) float), with
    ``depth`` also depth (1, g, g) metres (preprocess.depth_grid; zeros where the set has no depth folder), an
    input of a depth-aware head rather than a target, and with ``gravity`` the image record's up vector and pinhole
    turned into preprocess.depth_input's gravity channels after it (zeros for a record without them); meta is
    dict(image_id, height, width). Training samples are augmented with a generator seeded by (seed, epoch, index),
    so a run is reproducible and a resumed run sees the same samples; ``depth_noise`` corrupts the depth grid and
    the up vector likewise (augment.corrupt_depth, corrupt_up), augmented or not. ``mirror`` (without ``train``)
    flips half the samples left-right, seeded likewise, their depth input too: the gravity channels of a flipped grid
    are those of the mirrored scene (the up vector's x negated) seen with the principal point mirrored
    (cx -> W - 1 - cx), so a depth-aware head also trains on mirrored scenes.
    """

    def __init__(
        self,
        data_dir: Path,
        split: str,
        classes: Sequence[str],
        input_size: int,
        *,
        train: bool = False,
        seed: int = 0,
        depth: bool = False,
        depth_noise: bool = False,
        gravity: bool = False,
        mirror: bool = False,
    ) -> None:
        if depth and train:
            raise ValueError("augmentation does not move the depth: a depth input needs train=False")
        if mirror and train:
            raise ValueError("augmentation already mirrors: mirror is for train=False")
        if gravity and not depth:
            raise ValueError("the gravity channels follow the depth input: gravity needs depth")
        self.files = split_files(data_dir, split)
        self.depth, self.depth_noise, self.gravity = depth, depth_noise, gravity
        self.has_depth = depth_folder(self.files.images).is_dir()
        self.coco = load_coco(self.files.annotations)
        self.has_gravity = all(_sees_gravity(r) for r in self.coco.imgs.values())
        self.classes = list(classes)
        self.labels = category_to_label(self.coco, self.classes)
        self.image_ids = sorted(self.coco.imgs)
        self.input_size = input_size
        self.train, self.mirror = train, mirror
        self.seed = seed
        self.epoch = 0
        self.mean_rgb = np.asarray(MEAN, dtype=np.float32)

    def __len__(self) -> int:
        return len(self.image_ids)

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation stream of an epoch."""
        self.epoch = epoch

    def load(self, index: int) -> tuple[np.ndarray, Sample]:
        """The original RGB image and its trainable instances (crowd and unknown-category ones left out)."""
        info = self.coco.imgs[self.image_ids[index]]
        path = image_path(self.files, info["file_name"])
        try:
            rgb = np.array(Image.open(path).convert("RGB"))
        except OSError as exc:
            raise InputError(f"{path}: cannot read image ({exc})") from exc
        h, w = rgb.shape[:2]
        boxes, labels, masks = [], [], []
        for ann in self.coco.imgToAnns.get(info["id"], []):
            label = self.labels.get(ann["category_id"])
            if label is None or ann.get("iscrowd", 0):
                continue
            require_box_and_mask(self.files.annotations, ann)
            mask = annotation_mask(ann["segmentation"], h, w)
            x, y, bw, bh = ann["bbox"]
            box = np.clip([x, y, x + bw, y + bh], 0, [w, h, w, h])
            if not mask.any() or box[2] - box[0] < 1 or box[3] - box[1] < 1:
                continue
            boxes.append(box)
            labels.append(label)
            masks.append(mask)
        sample = Sample(
            rgb,
            np.asarray(boxes, dtype=np.float32).reshape(-1, 4),
            np.asarray(labels, dtype=np.int64),
            np.asarray(masks, dtype=np.uint8).reshape(-1, h, w),
        )
        return rgb, sample

    def load_depth(self, index: int, shape: tuple[int, int]) -> np.ndarray | None:
        """(H, W) float32 metres of an image (None where the set has no depth folder); InputError naming the file
        when it is missing, unreadable or not the image's size."""
        if not self.has_depth:
            return None
        path = depth_file(self.files.images, self.coco.imgs[self.image_ids[index]]["file_name"])
        raw = load_depth_mm(path, depth_scale=1000.0)
        if raw.shape != shape:
            raise InputError(f"{path}: {raw.shape[1]}x{raw.shape[0]} pixels, its image is {shape[1]}x{shape[0]}")
        return raw.astype(np.float32) / 1000.0

    def _depth_input(self, index: int, shape: tuple[int, int]) -> torch.Tensor:
        """The (1, g, g) depth grid of an image, corrupted with ``depth_noise``, and with ``gravity`` its
        gravity_grid channels after it; zeros without depth (or without an up vector and pinhole)."""
        g = depth_grid_size(self.input_size)
        depth = self.load_depth(index, shape)
        grid = np.zeros((g, g), np.float32) if depth is None else depth_grid(depth, self.input_size)
        if self.depth_noise and depth is not None:
            grid = corrupt_depth(grid, np.random.default_rng([self.seed, self.epoch, index, 1]))
        up, camera = None, None
        seen = self.camera_pose(index, shape) if self.gravity else None
        if seen is not None:
            up, camera = seen
            if self.depth_noise:
                up = corrupt_up(up, np.random.default_rng([self.seed, self.epoch, index, 2]))
        return torch.from_numpy(depth_input(grid, self.gravity, up, camera))

    def camera_pose(self, index: int, shape: tuple[int, int]) -> tuple[np.ndarray, CameraIntrinsics] | None:
        """The up vector (camera optical frame) and pinhole of an image of ``shape`` from its record; None for a
        record without them (COCO's)."""
        info = self.coco.imgs[self.image_ids[index]]
        if not _sees_gravity(info):
            return None
        return np.asarray(info[UP_FIELD], np.float64), CameraIntrinsics(shape[1], shape[0], *info[PINHOLE_FIELD])

    def __getitem__(self, index: int) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, int]]:
        rgb, sample = self.load(index)
        if self.train:
            rng = np.random.default_rng([self.seed, self.epoch, index])
            sample = augment(sample, self.input_size, self.mean_rgb, rng)
        else:
            sample = resize(sample, self.input_size)
        flipped = self.mirror and np.random.default_rng([self.seed, self.epoch, index, 3]).random() < 0.5
        if flipped:
            sample = flip_left_right(sample)
        image = to_tensor(sample.image, self.input_size)[0]
        target = {
            "boxes": torch.from_numpy(sample.boxes / self.input_size).float(),
            "labels": torch.from_numpy(sample.labels).long(),
            "masks": torch.from_numpy(sample.masks).float(),
        }
        if self.depth:
            depth = self._depth_input(index, rgb.shape[:2])
            target["depth"] = depth.flip(-1) if flipped else depth
        meta = {"image_id": int(self.image_ids[index]), "height": rgb.shape[0], "width": rgb.shape[1]}
        return image, target, meta

    def category_ids(self) -> dict[int, int]:
        """The data set's own category id of each model class it has (class index -> id), for results files that
        standard tools score against the original annotations; InputError when two categories share a class."""
        ids: dict[int, int] = {}
        for cat_id, label in sorted(self.labels.items()):
            if label in ids:
                raise InputError(
                    f"{self.files.annotations}: categories {ids[label]} and {cat_id} both match class "
                    f"'{self.classes[label]}'; evaluation needs one category per class"
                )
            ids[label] = cat_id
        return ids

    def ground_truth(self) -> dict[str, Any]:
        """This split's annotations of the model's classes, with the data set's own image and category ids (named
        by the model's class names); InputError naming the file when there is nothing to score against."""
        ann_file, dataset = self.files.annotations, self.coco.dataset
        if not dataset["images"]:
            raise InputError(f"{ann_file}: no images, so no ground truth to evaluate against")
        if not dataset["annotations"]:
            raise InputError(f"{ann_file}: no annotations, so no ground truth to evaluate against")
        orphans = [a for a in dataset["annotations"] if a["image_id"] not in self.coco.imgs]
        if orphans:
            raise InputError(
                f"{ann_file}: annotation {orphans[0]['id']} refers to image {orphans[0]['image_id']}, which is not "
                f"in 'images' ({len(orphans)} of {len(dataset['annotations'])} annotations are orphans)"
            )
        self.category_ids()  # one category per class, or an error before any scoring
        anns = [a for a in dataset["annotations"] if a["category_id"] in self.labels]
        if not anns:
            raise InputError(
                f"{ann_file}: no annotation of the model's classes ({', '.join(self.classes)}), so no ground truth"
            )
        for ann in anns:
            require_box_and_mask(ann_file, ann)
        cats = [
            {**c, "name": self.classes[self.labels[c["id"]]]} for c in dataset["categories"] if c["id"] in self.labels
        ]
        return {"images": dataset["images"], "annotations": anns, "categories": cats}


def require_box_and_mask(ann_file: Path, ann: dict[str, Any]) -> None:
    """InputError naming the file and the annotation when it has no [x, y, w, h] bbox or no segmentation."""
    bbox = ann.get("bbox")
    if "bbox" not in ann:
        raise InputError(f"{ann_file}: annotation {ann['id']} has no 'bbox'")
    if not (isinstance(bbox, list) and len(bbox) == 4 and all(isinstance(v, int | float) for v in bbox)):
        raise InputError(f"{ann_file}: annotation {ann['id']}: 'bbox' is not [x, y, width, height] ({bbox!r})")
    if "segmentation" not in ann:
        raise InputError(f"{ann_file}: annotation {ann['id']} has no 'segmentation'")


def collate(
    batch: list[tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, int]]],
) -> tuple[torch.Tensor, list[dict[str, torch.Tensor]], list[dict[str, int]]]:
    """Stack images; keep targets and metas as per-image lists (instance counts differ)."""
    images, targets, metas = zip(*batch, strict=True)
    return torch.stack(images), list(targets), list(metas)


class JoinedSplits(ConcatDataset):
    """The train splits of several data sets as one (indices run through the first set, then the next): a run
    that learns from more than one domain. ``set_epoch`` reaches every set; each seeds its augmentation by (seed,
    epoch, its own index), so every set's samples are the ones it gives alone."""

    datasets: list[CocoSegmentation]

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation stream of an epoch in every set."""
        for s in self.datasets:
            s.set_epoch(epoch)
