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
people side by side) stay one region. Where the head is unsure (a far person, a door it half calls wall) the argmax
misses or cuts short what its probabilities still show, so each other class also offers the regions where its
probability reaches CANDIDATE_PROBABILITY, as a detector keeps its low-scored detections.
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
CANDIDATE_PROBABILITY = 0.1
"""Each class but the level ones also has the connected regions where the head gives it at least this probability
as instances (candidates), scored by their mean probability of the class like the class image's regions; those
hold only pixels the class wins, so a candidate around one scores lower. Chosen on the wide validation split with the
sixteenth session's head (`python sample_data/segmenter_errors.py candidates --model M --split val`: region AP50
54.1% without candidates; 54.8 / 56.0 / 56.7 / 56.6% at 0.3 / 0.2 / 0.1 / 0.05); the ground's candidates lose there
(its AP50 92.1 -> 88.4%): its split pieces are the instances, a candidate spans them."""
DUPLICATE_IOU = 0.7
"""A candidate whose mask IoU with one of its class's regions exceeds this is that region again: left out (at 0.6 /
0.8 validation's region AP50 is 55.9 / 55.6% with candidates at 0.2, 56.0% at 0.7)."""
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


def _components(
    labels: np.ndarray, count: int, probability: np.ndarray, min_pixels: int
) -> tuple[list[tuple[float, int, tuple[slice, ...]]], np.ndarray]:
    """(mean ``probability``, label, box) of each of the components 1..``count`` of ``labels`` with at least
    ``min_pixels`` pixels, and the pixel count of every component (0 for those left out and for label 0)."""
    sizes = np.bincount(labels.ravel(), minlength=count + 1)
    sums = np.bincount(labels.ravel(), weights=probability.ravel(), minlength=count + 1)
    sizes[0] = 0
    sizes[sizes < min_pixels] = 0
    kept = [
        (float(sums[k] / sizes[k]), k, box)
        for k, box in enumerate(ndimage.find_objects(labels), start=1)
        if box is not None and sizes[k] > 0
    ]
    return kept, sizes


def _largest_iou(mask: np.ndarray, labels: np.ndarray, sizes: np.ndarray) -> float:
    """The largest mask IoU between ``mask`` and a component of ``labels`` (``sizes``: their whole pixel counts, 0
    for those that do not count), both cut to ``mask``'s box, which holds every pixel they share."""
    inter = np.bincount(labels[mask], minlength=sizes.size)[1:]
    union = mask.sum() + sizes[1:] - inter
    return float(np.max(np.where(sizes[1:] > 0, inter / union, 0.0), initial=0.0))


def class_regions(
    class_image: np.ndarray,
    probabilities: np.ndarray,
    classes: list[str],
    heights: np.ndarray | None = None,
    level_classes: Collection[str] = LEVEL_CLASSES,
    jump: float = LEVEL_JUMP_M,
    min_pixels: int = MIN_PIXELS,
    candidate_probability: float | None = CANDIDATE_PROBABILITY,
    candidate_classes: Collection[str] | None = None,
    duplicate_iou: float = DUPLICATE_IOU,
) -> Detections:
    """Instances of a class image ((H, W) uint8, class index + 1, 0 background; predictor.class_image, so with a
    checkpoint that paints instance masks over the head's labels, partly those masks): the connected regions
    (4-connected) of each class with at least ``min_pixels`` pixels, those of ``level_classes`` split at height
    jumps between two of their pixels and joined at one height (join_levels) when ``heights`` ((H, W) metres, NaN
    unknown; pixel_heights) are given; the candidates of ``candidate_classes`` (None: every class not in
    ``level_classes``) too, the connected regions of at least ``min_pixels`` pixels where its probability is at
    least ``candidate_probability`` (None: no candidates) that are none of its regions again (mask IoU above
    ``duplicate_iou``); at most MAX_REGIONS, the best scored. ``probabilities``: (H, W,
    C+1) the head's per-class probabilities, background first (semantic_head.class_probabilities). Scores: the
    mean probability of the class over the instance; boxes enclose its pixels (x2, y2 exclusive)."""
    labelled = np.take_along_axis(probabilities, class_image[..., None].astype(np.int64), axis=2)[..., 0]
    found: list[tuple[float, int, tuple[slice, ...], np.ndarray]] = []
    for index, name in enumerate(classes):
        region = class_image == index + 1
        if not region.any():
            components, count = np.zeros(region.shape, np.int32), 0
        elif heights is not None and name in level_classes:
            cut = discontinuities(heights, jump, region) | np.isnan(heights)
            components, count = join_levels(*split_at(region, cut), heights, jump)
        else:
            components, count = ndimage.label(region, FOUR_NEIGHBOURS)
        kept, sizes = _components(components, count, labelled, min_pixels)  # a speck left out: size 0, no region
        found += [(score, index, box, components[box] == k) for score, k, box in kept]
        offers = name not in level_classes if candidate_classes is None else name in candidate_classes
        if not offers or candidate_probability is None:
            continue
        probability = probabilities[..., index + 1]
        candidates, n = ndimage.label(probability >= candidate_probability, FOUR_NEIGHBOURS)
        for score, k, box in _components(candidates, n, probability, min_pixels)[0]:
            inside = candidates[box] == k
            if _largest_iou(inside, components[box], sizes) <= duplicate_iou:
                found.append((score, index, box, inside))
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
