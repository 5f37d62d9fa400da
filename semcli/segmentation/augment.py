"""SSD-style training augmentations as YOLACT uses them (photometric distortion, expand, IoU-constrained
random crop, mirror) and the final resize to the square network input; NumPy and OpenCV, seeded by a Generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from semcli.segmentation.box_utils import box_iou
from semcli.segmentation.preprocess import resize_image, resize_mask

CROP_MIN_IOUS: tuple[float | None, ...] = (None, 0.1, 0.3, 0.7, 0.9, float("-inf"))
"""Crop modes of SSD's RandomSampleCrop: None keeps the image, a number is the minimum IoU with some box."""
MIN_BOX_PIXELS = 4.0
"""Boxes narrower or lower than this at the input size are dropped (YOLACT's discard_box_width/height)."""


@dataclass
class Sample:
    """One image with its instances: uint8 RGB (H,W,3), boxes (N,4) x1y1x2y2 pixels, masks (N,H,W) uint8."""

    image: np.ndarray
    boxes: np.ndarray
    labels: np.ndarray
    masks: np.ndarray

    def keep(self, sel: np.ndarray) -> Sample:
        """The sample restricted to the selected instances."""
        return Sample(self.image, self.boxes[sel], self.labels[sel], self.masks[sel])


def shift_hue_saturation(rgb: np.ndarray, hue_deg: float, saturation: float) -> np.ndarray:
    """float32 RGB on 0..255 with its hue turned by hue_deg and its saturation scaled (at most 1), through OpenCV's
    float HSV (hue in degrees, no 8-bit rounding)."""
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.float32), cv2.COLOR_RGB2HSV)
    hsv[..., 0] = (hsv[..., 0] + hue_deg) % 360.0
    hsv[..., 1] = np.clip(hsv[..., 1] * saturation, 0.0, 1.0)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def photometric_distort(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random brightness, contrast (before or after), saturation and hue, each with probability 1/2 (SSD)."""
    img = image.astype(np.float32)
    if rng.random() < 0.5:
        img += rng.uniform(-32.0, 32.0)
    contrast_first = rng.random() < 0.5
    if contrast_first and rng.random() < 0.5:
        img *= rng.uniform(0.5, 1.5)
    img = np.clip(img, 0.0, 255.0)
    saturation = rng.uniform(0.5, 1.5) if rng.random() < 0.5 else 1.0
    hue = rng.uniform(-18.0, 18.0) if rng.random() < 0.5 else 0.0
    if saturation != 1.0 or hue != 0.0:
        img = shift_hue_saturation(img, hue, saturation)
    if not contrast_first and rng.random() < 0.5:
        img *= rng.uniform(0.5, 1.5)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def rescale(sample: Sample, width: int, height: int) -> Sample:
    """The sample at width x height: image by resize_image, masks nearest neighbour, boxes scaled."""
    h, w = sample.image.shape[:2]
    if (w, h) == (width, height):
        return sample
    image = resize_image(sample.image, width, height)
    masks = np.zeros((len(sample.masks), height, width), dtype=np.uint8)
    for i, m in enumerate(sample.masks):
        masks[i] = resize_mask(m, width, height)
    boxes = sample.boxes * np.array([width / w, height / h, width / w, height / h], dtype=np.float32)
    return Sample(image, boxes, sample.labels, masks)


def limit_size(sample: Sample, max_side: int) -> Sample:
    """Downscale (keeping the aspect ratio) so that the longer side is at most max_side pixels."""
    h, w = sample.image.shape[:2]
    scale = max_side / max(h, w)
    return sample if scale >= 1.0 else rescale(sample, max(1, round(w * scale)), max(1, round(h * scale)))


def expand(
    sample: Sample, mean_rgb: np.ndarray, rng: np.random.Generator, max_ratio: float = 4.0, max_side: int | None = None
) -> Sample:
    """With probability 1/2 put the image at a random spot of a canvas up to max_ratio larger, filled with the mean;
    with max_side the image is shrunk first so that the canvas stays within max_side pixels (cheaper, same view)."""
    if rng.random() < 0.5:
        return sample
    ratio = rng.uniform(1.0, max_ratio)
    fx, fy = rng.uniform(0.0, 1.0), rng.uniform(0.0, 1.0)
    if max_side is not None:
        sample = limit_size(sample, int(max_side / ratio))
    h, w = sample.image.shape[:2]
    big_h, big_w = int(h * ratio), int(w * ratio)
    left, top = int(fx * (big_w - w)), int(fy * (big_h - h))
    canvas = np.empty((big_h, big_w, 3), dtype=np.uint8)
    canvas[:] = np.clip(np.asarray(mean_rgb) + 0.5, 0, 255).astype(np.uint8)
    canvas[top : top + h, left : left + w] = sample.image
    masks = np.zeros((len(sample.masks), big_h, big_w), dtype=np.uint8)
    masks[:, top : top + h, left : left + w] = sample.masks
    boxes = sample.boxes + np.array([left, top, left, top], dtype=np.float32)
    return Sample(canvas, boxes, sample.labels, masks)


def random_crop(sample: Sample, rng: np.random.Generator, tries: int = 50) -> Sample:
    """SSD's RandomSampleCrop: a crop 0.3-1 of each side (aspect 1/2-2) whose IoU with some box meets a random
    minimum; boxes whose centre falls outside are dropped, masks are cropped, boxes re-fitted to the crop."""
    h, w = sample.image.shape[:2]
    if len(sample.boxes) == 0:
        return sample
    while True:
        min_iou = CROP_MIN_IOUS[int(rng.integers(len(CROP_MIN_IOUS)))]
        if min_iou is None:
            return sample
        for _ in range(tries):
            cw, ch = rng.uniform(0.3 * w, w), rng.uniform(0.3 * h, h)
            if not 0.5 <= ch / cw <= 2.0:
                continue
            left, top = rng.uniform(0.0, w - cw), rng.uniform(0.0, h - ch)
            rect = np.array([left, top, left + cw, top + ch]).astype(np.int64)
            if rect[2] - rect[0] < 2 or rect[3] - rect[1] < 2:
                continue
            ious = box_iou(torch.from_numpy(sample.boxes), torch.from_numpy(rect[None].astype(np.float32)))
            if ious.max() < min_iou:
                continue
            centres = (sample.boxes[:, :2] + sample.boxes[:, 2:]) / 2.0
            inside = np.all((centres > rect[:2]) & (centres < rect[2:]), axis=1)
            if not inside.any():
                continue
            kept = sample.keep(inside)
            image = kept.image[rect[1] : rect[3], rect[0] : rect[2]]
            masks = kept.masks[:, rect[1] : rect[3], rect[0] : rect[2]]
            boxes = np.concatenate(
                [np.maximum(kept.boxes[:, :2], rect[:2]), np.minimum(kept.boxes[:, 2:], rect[2:])], 1
            )
            boxes = (boxes - np.tile(rect[:2], 2)).astype(np.float32)
            return Sample(image, boxes, kept.labels, masks)


def flip_left_right(sample: Sample) -> Sample:
    """The image, masks and boxes mirrored left-right."""
    w = sample.image.shape[1]
    boxes = sample.boxes.copy()
    boxes[:, [0, 2]] = w - sample.boxes[:, [2, 0]]
    return Sample(sample.image[:, ::-1].copy(), boxes, sample.labels, sample.masks[:, :, ::-1].copy())


def mirror(sample: Sample, rng: np.random.Generator) -> Sample:
    """With probability 1/2 flip the image, masks and boxes left-right."""
    return sample if rng.random() < 0.5 else flip_left_right(sample)


def resize(sample: Sample, size: int) -> Sample:
    """Resize to the square size x size network input (YOLACT ignores the aspect ratio); instances left narrower
    or lower than MIN_BOX_PIXELS, or without a mask pixel, are dropped."""
    out = rescale(sample, size, size)
    wide = (out.boxes[:, 2] - out.boxes[:, 0] >= MIN_BOX_PIXELS) & (out.boxes[:, 3] - out.boxes[:, 1] >= MIN_BOX_PIXELS)
    return out.keep(wide & out.masks.any(axis=(1, 2)))


def augment(sample: Sample, size: int, mean_rgb: np.ndarray, rng: np.random.Generator) -> Sample:
    """YOLACT's training pipeline: photometric distortion, expand, random crop, mirror, resize. The work happens
    at most at twice the input size (larger images are shrunk first), which barely changes what the network sees."""
    sample = limit_size(sample, 2 * size)
    sample = Sample(photometric_distort(sample.image, rng), sample.boxes, sample.labels, sample.masks)
    sample = mirror(random_crop(expand(sample, mean_rgb, rng, max_side=2 * size), rng), rng)
    return resize(sample, size)


DEPTH_DROP = 0.15
"""Share of training images whose depth is withheld whole, so a depth-aware head still labels RGB-only images."""
DEPTH_HOLES = 0.05
"""Share of the remaining cells made unknown (the D455's holes at edges, dark and glossy surfaces)."""
DEPTH_LOG_NOISE = 0.01
"""σ of per-cell multiplicative noise (ln z): a D455 measures ~1% at 3 m, about this after the grid's averaging."""


def corrupt_depth(grid: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A training image's depth grid (metres, 0 unknown) as a sensor would give it: all unknown for DEPTH_DROP of
    the images, else DEPTH_HOLES of the cells unknown and the rest scaled by exp(N(0, DEPTH_LOG_NOISE))."""
    if rng.random() < DEPTH_DROP:
        return np.zeros_like(grid)
    kept = rng.random(grid.shape) >= DEPTH_HOLES
    noise = np.exp(rng.normal(0.0, DEPTH_LOG_NOISE, grid.shape))
    return np.where(kept, grid * noise, 0.0).astype(np.float32)


GRAVITY_DROP = 0.1
"""Share of training images (with depth) whose up vector is withheld, so a gravity-aware head still labels
frames without a pose."""
GRAVITY_TILT_DEG = 2.0
"""σ (deg) about each horizontal axis of the tilt added to a training image's up vector: an IMU's attitude error."""


def corrupt_up(up: np.ndarray, rng: np.random.Generator) -> np.ndarray | None:
    """A training image's up vector as a pose estimate would give it: None for GRAVITY_DROP of the images, else
    tilted by a random rotation (σ GRAVITY_TILT_DEG about two axes perpendicular to it)."""
    if rng.random() < GRAVITY_DROP:
        return None
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    side = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    across = np.cross(up, side)
    a, b = np.radians(rng.normal(0.0, GRAVITY_TILT_DEG, 2))
    tilted = up + math.tan(a) * side + math.tan(b) * across
    return tilted / np.linalg.norm(tilted)
