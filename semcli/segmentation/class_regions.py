"""Instances grouped from the class image: each class's connected regions, those of a level class (ground) also
split where the surface's height jumps between neighbouring pixels, each scored by its mean class probability.

The dense head labels pixels far better than the lite network's prototype masks delimit instances (wide test split:
pixel IoU of stairs 71%, their prototype mask AP 4.8%), and build-map uses the class image: its regions are the
instances the map's classes come from. A floor and the landing above it are two ground instances that meet in the
image at the landing's edge, where the heights on either side differ by the staircase's rise; a level surface never
jumps by LEVEL_JUMP_M between neighbouring pixels, a riser (stairs) or a person's limbs do, so only level classes are
split. Touching instances of one class that do not jump (two people side by side) stay one region.
"""

from __future__ import annotations

from collections.abc import Collection

import numpy as np
from scipy import ndimage

from semcli.geometry import CameraIntrinsics
from semcli.segmentation.postprocess import Detections

LEVEL_CLASSES = ("ground",)
"""Classes whose regions are split at height jumps: surfaces that are level where they are one instance."""
LEVEL_JUMP_M = 0.10
"""Height difference between neighbouring pixels that separates two level surfaces: below the lowest riser (12 cm)
and far above a level floor's step between pixels (millimetres, with depth noise a centimetre)."""
MIN_PIXELS = 64
"""Regions smaller than this are left out: specks of a class along another's edge, not objects (a person 10 m away
is ~400 pixels at 848x480)."""


def pixel_heights(depth: np.ndarray, up: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    """(H, W) height of each pixel's point along ``up`` (the unit vector against gravity in the camera's optical
    frame), relative to the camera; NaN where the depth is unknown (0)."""
    heights = camera.back_project(depth) @ np.asarray(up, np.float64)
    return np.where(depth > 0, heights, np.nan)


def height_jumps(heights: np.ndarray, jump: float) -> np.ndarray:
    """(H, W) bool: pixels with a 4-neighbour more than ``jump`` higher or lower, or without a height (NaN)."""
    out = np.isnan(heights)
    with np.errstate(invalid="ignore"):
        rows = np.abs(np.diff(heights, axis=0)) > jump
        cols = np.abs(np.diff(heights, axis=1)) > jump
    out[1:] |= rows
    out[:-1] |= rows
    out[:, 1:] |= cols
    out[:, :-1] |= cols
    return out


def split_at(region: np.ndarray, cut: np.ndarray) -> tuple[np.ndarray, int]:
    """Connected components of ``region`` without the ``cut`` pixels, the cut pixels of the region then given to the
    nearest component (Euclidean); the plain components where nothing is left after the cut."""
    labels, count = ndimage.label(region & ~cut)
    if count == 0:
        return ndimage.label(region)
    _, (rows, cols) = ndimage.distance_transform_edt(labels == 0, return_indices=True)
    return np.where(region, labels[rows, cols], 0), count


def class_regions(
    class_image: np.ndarray,
    probability: np.ndarray,
    classes: list[str],
    heights: np.ndarray | None = None,
    level_classes: Collection[str] = LEVEL_CLASSES,
    jump: float = LEVEL_JUMP_M,
    min_pixels: int = MIN_PIXELS,
) -> Detections:
    """Instances of a class image ((H, W) uint8, class index + 1, 0 background): the connected regions (4-connected)
    of each class with at least ``min_pixels`` pixels, those of ``level_classes`` split at height jumps when
    ``heights`` ((H, W) metres, NaN unknown; pixel_heights) are given. Scores: the mean of ``probability`` ((H, W),
    the head's probability of each pixel's label) over the region; boxes enclose the region's pixels."""
    labels, scores, boxes, masks = [], [], [], []
    for index, name in enumerate(classes):
        region = class_image == index + 1
        if not region.any():
            continue
        if heights is not None and name in level_classes:
            components, count = split_at(region, height_jumps(heights, jump))
        else:
            components, count = ndimage.label(region)
        sizes = np.bincount(components.ravel(), minlength=count + 1)
        sums = np.bincount(components.ravel(), weights=probability.ravel(), minlength=count + 1)
        for k, found in enumerate(ndimage.find_objects(components), start=1):
            if found is None or sizes[k] < min_pixels:
                continue
            rows, cols = found
            labels.append(index)
            scores.append(sums[k] / sizes[k])
            boxes.append((cols.start, rows.start, cols.stop, rows.stop))
            masks.append(components == k)
    height, width = class_image.shape
    return Detections(
        labels=np.asarray(labels, np.int64),
        scores=np.asarray(scores, np.float32),
        boxes=np.asarray(boxes, np.float32).reshape(-1, 4),
        masks=np.asarray(masks, bool).reshape(-1, height, width),
    )
