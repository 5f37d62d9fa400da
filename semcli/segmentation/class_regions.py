"""Instances grouped from the class image: each class's connected regions, those of a level class (ground) also
split where the surface's height jumps between neighbouring pixels and joined where apart in the image at one height,
each scored by its mean class probability.

The dense head labels pixels far better than the lite network's prototype masks delimit instances (wide test split:
pixel IoU of stairs 71%, their prototype mask AP 4.8%), and build-map uses the class image: its regions are the
instances the map's classes come from. A floor and the landing above it are two ground instances that meet in the
image at the landing's edge, where the heights on either side differ by the staircase's rise; a level surface never
jumps by LEVEL_JUMP_M between neighbouring pixels, a riser (stairs) or a person's limbs do, so only level classes are
split. And the floor seen on both sides of a staircase or a person is one floor: pieces of a level class whose
median heights agree within LEVEL_JUMP_M are one instance. Touching instances of one class that do not jump (two
people side by side) stay one region.
"""

from __future__ import annotations

from collections.abc import Collection

import numpy as np
from scipy import ndimage

from semcli.geometry import CameraIntrinsics, discontinuities, unit_vector
from semcli.segmentation.postprocess import Detections

LEVEL_CLASSES = ("ground",)
"""Classes whose regions are split at height jumps: surfaces that are level where they are one instance."""
LEVEL_JUMP_M = 0.10
"""Height difference that separates two level surfaces, between neighbouring pixels and between pieces' median
heights: below the lowest riser (12 cm) and far above a level floor's step between pixels (millimetres, with depth
noise a centimetre)."""
MIN_PIXELS = 64
"""Regions smaller than this are left out: specks of a class along another's edge, not objects (a person 10 m away
is ~400 pixels at 848x480)."""
FOUR_NEIGHBOURS = ndimage.generate_binary_structure(2, 1)
"""The 4-connected footprint (a cross) that labels and grows regions."""
MAX_REGIONS = 100
"""Regions kept per image, the best scored: COCO's evaluation scores at most 100 detections an image."""


def pixel_heights(depth: np.ndarray, up: np.ndarray, camera: CameraIntrinsics) -> np.ndarray | None:
    """(H, W) height of each pixel's point along ``up`` (against gravity, in the camera's optical frame; normalised
    here), relative to the camera; NaN where the depth is unknown (0). None where ``up`` is not a finite non-zero
    vector: no heights to split by."""
    up = unit_vector(up)
    if up is None:
        return None
    heights = camera.back_project(depth) @ up
    return np.where(depth > 0, heights, np.nan)


def split_at(region: np.ndarray, cut: np.ndarray) -> tuple[np.ndarray, int]:
    """Labels 1..n of ``region``'s pieces: each connected component split into the components it has without the
    ``cut`` pixels, its cut pixels then grown into from their neighbours within the component (a 4-connected
    dilation a pixel a step, so a label never crosses a gap outside it); a component with nothing left after the
    cut stays whole."""
    pieces, _ = ndimage.label(region, FOUR_NEIGHBOURS)
    out = np.zeros(region.shape, np.int64)
    total = 0
    for k, box in enumerate(ndimage.find_objects(pieces), start=1):
        piece = pieces[box] == k
        cores, n = ndimage.label(piece & ~cut[box], FOUR_NEIGHBOURS)
        if n == 0:
            out[box][piece] = total + 1
            total += 1
            continue
        todo = piece & (cores == 0)
        while todo.any():
            grown = ndimage.grey_dilation(cores, footprint=FOUR_NEIGHBOURS)
            take = todo & (grown > 0)
            cores[take] = grown[take]
            todo &= ~take
        out[box][piece] = cores[piece] + total
        total += n
    return out, total


def join_levels(pieces: np.ndarray, count: int, heights: np.ndarray, jump: float) -> tuple[np.ndarray, int]:
    """Pieces (labels 1..count) relabelled so that those whose median heights (NaN ignored) agree within ``jump``
    share a label: largest first, each joins the first level whose largest piece's median is within ``jump`` of its
    own; a piece without any height stays alone."""
    sizes = np.bincount(pieces.ravel(), minlength=count + 1)
    boxes = ndimage.find_objects(pieces)
    levels: list[float] = []
    new = np.zeros(count + 1, np.int64)
    for k in sorted(range(1, count + 1), key=lambda k: -sizes[k]):
        box = boxes[k - 1]
        found = heights[box][pieces[box] == k]
        median = float(np.nanmedian(found)) if np.isfinite(found).any() else np.nan
        level = next((i for i, h in enumerate(levels) if abs(h - median) <= jump), None)  # never for NaN
        if level is None:
            level = len(levels)
            levels.append(median)
        new[k] = level + 1
    return new[pieces], len(levels)


def class_regions(
    class_image: np.ndarray,
    probability: np.ndarray,
    classes: list[str],
    heights: np.ndarray | None = None,
    level_classes: Collection[str] = LEVEL_CLASSES,
    jump: float = LEVEL_JUMP_M,
    min_pixels: int = MIN_PIXELS,
) -> Detections:
    """Instances of a class image ((H, W) uint8, class index + 1, 0 background; predictor.class_image, so with a
    checkpoint that paints instance masks over the head's labels, partly those masks): the connected regions
    (4-connected) of each class with at least ``min_pixels`` pixels, those of ``level_classes`` split at height
    jumps between two of their pixels and joined at one height (join_levels) when ``heights`` ((H, W) metres, NaN
    unknown; pixel_heights) are given; at most MAX_REGIONS, the best scored. Scores: the mean of ``probability``
    ((H, W), the head's probability of each pixel's label) over the region; boxes enclose the region's pixels (x2,
    y2 exclusive)."""
    found: list[tuple[float, int, tuple[slice, ...], np.ndarray]] = []
    for index, name in enumerate(classes):
        region = class_image == index + 1
        if not region.any():
            continue
        if heights is not None and name in level_classes:
            cut = discontinuities(heights, jump, region) | np.isnan(heights)
            components, count = join_levels(*split_at(region, cut), heights, jump)
        else:
            components, count = ndimage.label(region, FOUR_NEIGHBOURS)
        sizes = np.bincount(components.ravel(), minlength=count + 1)
        sums = np.bincount(components.ravel(), weights=probability.ravel(), minlength=count + 1)
        for k, box in enumerate(ndimage.find_objects(components), start=1):
            if box is not None and sizes[k] >= min_pixels:
                found.append((float(sums[k] / sizes[k]), index, box, components[box] == k))
    found = sorted(found, key=lambda f: -f[0])[:MAX_REGIONS]
    masks = np.zeros((len(found), *class_image.shape), bool)
    boxes = np.zeros((len(found), 4), np.float32)
    for i, (_, _, (rows, cols), inside) in enumerate(found):
        masks[i][rows, cols] = inside
        boxes[i] = cols.start, rows.start, cols.stop, rows.stop
    return Detections(
        labels=np.asarray([f[1] for f in found], np.int64),
        scores=np.asarray([f[0] for f in found], np.float32),
        boxes=boxes,
        masks=masks,
    )
