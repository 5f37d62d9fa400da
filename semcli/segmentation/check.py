"""Data-set check: per-class statistics and bad annotations (empty or degenerate polygons, boxes outside the
image, stated area far from the mask's, unknown categories, orphans) and images (missing, undecodable, another size
than recorded) before a training run trusts them."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from rich.table import Table

from semcli.errors import first_line
from semcli.segmentation.data import (
    annotation_mask,
    category_to_label,
    image_path,
    load_coco,
    split_files,
    valid_polygons,
)

AREA_TOLERANCE = (0.1, 10.0)
"""(relative, pixels): a stated area further than this from the mask's pixel area is a mismatch (polygon areas
are geometric, mask areas are pixel counts, so small objects get the absolute slack)."""
BOX_SLACK_PX = 1.0
"""Boxes may exceed the image by this much (rounding) before they count as outside."""
UNREADABLE = ("missing image", "cannot decode image")
"""Problem kinds that stop a training run when it reaches the image (the others only drop an instance)."""


@dataclass(frozen=True)
class Problem:
    """One bad annotation or image."""

    image_id: int
    annotation_id: int | None
    kind: str
    detail: str

    def __str__(self) -> str:
        where = f"image {self.image_id}" + ("" if self.annotation_id is None else f" annotation {self.annotation_id}")
        return f"{where}: {self.kind}: {self.detail}"


@dataclass
class SplitReport:
    """Statistics of one split: images, images without annotations, instances and images per class, problems."""

    split: str
    annotations: Path
    images: int = 0
    unannotated_images: int = 0
    instances: Counter[str] = field(default_factory=Counter)
    images_with: Counter[str] = field(default_factory=Counter)
    ignored_categories: Counter[str] = field(default_factory=Counter)
    problems: list[Problem] = field(default_factory=list)

    @property
    def unreadable(self) -> list[Problem]:
        """The problems that make an image unusable (missing or undecodable)."""
        return [p for p in self.problems if p.kind in UNREADABLE]


def _segmentation_problem(segm: Any) -> str | None:
    """Why a COCO segmentation cannot be rasterised, or None."""
    if segm is None:
        return "no 'segmentation'"
    if isinstance(segm, list):
        if not segm:
            return "empty polygon list"
        if len(valid_polygons(segm)) < len(segm):
            return "polygon with fewer than 3 points or an odd coordinate count"
        return None
    if isinstance(segm, dict) and "counts" in segm and "size" in segm:
        return None
    return "segmentation is neither polygons nor RLE"


def check_annotation(ann: dict[str, Any], info: dict[str, Any], known_ids: set[int]) -> list[str]:
    """The problems of one annotation (kind: detail) against its image record and the known category ids."""
    kinds = []
    h, w = info["height"], info["width"]
    if ann.get("category_id") not in known_ids:
        kinds.append(f"unknown category: category_id {ann.get('category_id')} is not in 'categories'")
    segm_problem = _segmentation_problem(ann.get("segmentation"))
    if segm_problem:
        kinds.append(f"bad segmentation: {segm_problem}")
    bbox = ann.get("bbox")
    if bbox is None:
        kinds.append("bad box: no 'bbox'")
    elif not (isinstance(bbox, list) and len(bbox) == 4):
        kinds.append("bad box: bbox is not [x, y, w, h]")
    else:
        x, y, bw, bh = bbox
        if bw <= 0 or bh <= 0:
            kinds.append(f"degenerate box: width {bw} height {bh}")
        if x < -BOX_SLACK_PX or y < -BOX_SLACK_PX or x + bw > w + BOX_SLACK_PX or y + bh > h + BOX_SLACK_PX:
            kinds.append(f"box outside the image: {bbox} in {w}x{h}")
    if segm_problem is None or segm_problem.startswith("polygon"):
        mask = annotation_mask(ann.get("segmentation"), h, w)
        pixels = int(mask.sum())
        if pixels == 0:
            kinds.append("empty mask: the segmentation covers no pixel")
        elif "area" in ann and abs(float(ann["area"]) - pixels) > AREA_TOLERANCE[0] * pixels + AREA_TOLERANCE[1]:
            kinds.append(f"area mismatch: stated {ann['area']:.0f}, mask {pixels} px")
    return kinds


def image_problem(path: Path, info: dict[str, Any], *, decode: bool) -> tuple[str, str] | None:
    """(kind, detail) when the image file is missing or (with decode) does not decode as training reads it or has
    another size than its record; None when it is fine."""
    if not path.is_file():
        return "missing image", info["file_name"]
    if not decode:
        return None
    try:
        with Image.open(path) as img:
            size = img.convert("RGB").size
    except (OSError, ValueError, Image.DecompressionBombError) as exc:
        return "cannot decode image", f"{info['file_name']}: {first_line(exc)}"
    if size != (info["width"], info["height"]):
        return (
            "size mismatch",
            f"{info['file_name']} is {size[0]}x{size[1]}, the record says {info['width']}x{info['height']}",
        )
    return None


def check_split(data_dir: Path, split: str, classes: Sequence[str], *, decode: bool = False) -> SplitReport:
    """Check one split of a COCO-format data set against the model's class list; with decode, every image is
    decoded (slow on a large set), else only its presence is checked."""
    files = split_files(data_dir, split)
    coco = load_coco(files.annotations)
    labels = category_to_label(coco, classes)
    names = {c["id"]: c["name"] for c in coco.dataset["categories"]}
    report = SplitReport(split=split, annotations=files.annotations, images=len(coco.imgs))
    for image_id, info in sorted(coco.imgs.items()):
        problem = image_problem(image_path(files, info["file_name"]), info, decode=decode)
        if problem:
            report.problems.append(Problem(image_id, None, *problem))
        anns = coco.imgToAnns.get(image_id, [])
        if not anns:
            report.unannotated_images += 1
        seen = set()
        for ann in anns:
            for problem_text in check_annotation(ann, info, set(names)):
                kind, _, detail = problem_text.partition(": ")
                report.problems.append(Problem(image_id, ann.get("id"), kind, detail))
            cat = ann.get("category_id")
            if cat in labels:
                name = classes[labels[cat]]
                report.instances[name] += 1
                seen.add(name)
            elif cat in names:
                report.ignored_categories[names[cat]] += 1
        report.images_with.update(seen)
    for ann in coco.dataset["annotations"]:
        if ann["image_id"] not in coco.imgs:
            report.problems.append(Problem(ann["image_id"], ann["id"], "orphan", "its image_id is not in 'images'"))
    return report


def class_pixel_shares(data_dir: Path, split: str, classes: Sequence[str]) -> tuple[np.ndarray, int]:
    """(background + classes,) mean over a split's images of the share of the image each class's annotations cover
    (every image trains at one size, so each counts once whatever its resolution), background the rest; and the
    number of images. Areas are the annotations' stated ones (the mask's pixel count where none is stated); crowd
    annotations are skipped, as training skips them. Overlapping masks count once each, so a share is an upper
    bound of the class image's."""
    coco = load_coco(split_files(data_dir, split).annotations)
    labels = category_to_label(coco, classes)
    share = np.zeros((len(coco.imgs), len(classes) + 1), np.float64)
    row = {image_id: i for i, image_id in enumerate(coco.imgs)}
    for ann in coco.dataset["annotations"]:
        info = coco.imgs.get(ann.get("image_id"))
        if ann.get("category_id") not in labels or info is None or ann.get("iscrowd", 0):
            continue
        h, w = int(info["height"]), int(info["width"])
        area = ann.get("area")
        pixels = float(area) if area is not None else float(annotation_mask(ann.get("segmentation"), h, w).sum())
        share[row[info["id"]], labels[ann["category_id"]] + 1] += pixels / (h * w)
    share[:, 0] = np.clip(1.0 - share[:, 1:].sum(axis=1), 0.0, None)
    return (share.mean(axis=0) if len(share) else share.sum(axis=0)), len(share)


def report_table(report: SplitReport, classes: Sequence[str], name: str | None = None) -> Table:
    """A rich table of a split's per-class instance and image counts, titled ``name`` (default: the split's)."""
    title = f"{name or report.split}: {report.images} images, {report.unannotated_images} unannotated"
    table = Table(title=title)
    for col in ("class", "instances", "images"):
        table.add_column(col, justify="left" if col == "class" else "right")
    for name in classes:
        table.add_row(name, str(report.instances[name]), str(report.images_with[name]))
    ignored = sum(report.ignored_categories.values())
    if ignored:
        table.add_row(f"[dim]other categories ({len(report.ignored_categories)})[/]", str(ignored), "")
    return table
