"""Data-set check: per-class statistics and bad annotations (empty or degenerate polygons, boxes outside the
image, stated area far from the mask's, unknown categories, missing images) before a training run trusts them."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.table import Table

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


@dataclass(frozen=True)
class Problem:
    """One bad annotation or image."""

    image_id: int
    annotation_id: int | None
    kind: str
    detail: str


@dataclass
class SplitReport:
    """Statistics of one split: images, images without annotations, instances and images per class, problems."""

    split: str
    images: int = 0
    unannotated_images: int = 0
    instances: Counter[str] = field(default_factory=Counter)
    images_with: Counter[str] = field(default_factory=Counter)
    ignored_categories: Counter[str] = field(default_factory=Counter)
    problems: list[Problem] = field(default_factory=list)


def _segmentation_problem(segm: Any) -> str | None:
    """Why a COCO segmentation cannot be rasterised, or None."""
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
    if not (isinstance(bbox, list) and len(bbox) == 4):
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


def check_split(data_dir: Path, split: str, classes: Sequence[str]) -> SplitReport:
    """Check one split of a COCO-format data set against the model's class list."""
    files = split_files(data_dir, split)
    coco = load_coco(files.annotations)
    labels = category_to_label(coco, classes)
    names = {c["id"]: c["name"] for c in coco.dataset["categories"]}
    report = SplitReport(split=split, images=len(coco.imgs))
    for image_id, info in sorted(coco.imgs.items()):
        if not image_path(files, info["file_name"]).is_file():
            report.problems.append(Problem(image_id, None, "missing image", info["file_name"]))
        anns = coco.imgToAnns.get(image_id, [])
        if not anns:
            report.unannotated_images += 1
        seen = set()
        for ann in anns:
            for problem in check_annotation(ann, info, set(names)):
                kind, _, detail = problem.partition(": ")
                report.problems.append(Problem(image_id, ann.get("id"), kind, detail))
            cat = ann.get("category_id")
            if cat in labels:
                name = classes[labels[cat]]
                report.instances[name] += 1
                seen.add(name)
            elif cat in names:
                report.ignored_categories[names[cat]] += 1
        report.images_with.update(seen)
    return report


def report_table(report: SplitReport, classes: Sequence[str]) -> Table:
    """A rich table of a split's per-class instance and image counts."""
    title = f"{report.split}: {report.images} images, {report.unannotated_images} unannotated"
    table = Table(title=title)
    for col in ("class", "instances", "images"):
        table.add_column(col, justify="left" if col == "class" else "right")
    for name in classes:
        table.add_row(name, str(report.instances[name]), str(report.images_with[name]))
    ignored = sum(report.ignored_categories.values())
    if ignored:
        table.add_row(f"[dim]other categories ({len(report.ignored_categories)})[/]", str(ignored), "")
    return table
