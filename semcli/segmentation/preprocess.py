"""Image preprocessing shared by training and inference: OpenCV resizing (images and masks), square resize to the
input size, ImageNet normalisation."""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch
from torch import Tensor

MEAN = (123.675, 116.28, 103.53)
"""ImageNet per-channel mean, RGB order, on the 0..255 scale."""
STD = (58.395, 57.12, 57.375)
"""ImageNet per-channel standard deviation, RGB order, on the 0..255 scale."""


def normalize(images: Tensor) -> Tensor:
    """[B, 3, H, W] float RGB on 0..255 -> normalised network input."""
    mean = torch.tensor(MEAN, dtype=images.dtype, device=images.device).view(1, 3, 1, 1)
    std = torch.tensor(STD, dtype=images.dtype, device=images.device).view(1, 3, 1, 1)
    return (images - mean) / std


def resize_image(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W[, 3]) image at width x height: area averaging where it shrinks (no aliasing), bilinear where it grows."""
    h, w = image.shape[:2]
    if (w, h) == (width, height):
        return image
    shrink = width <= w and height <= h
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def resize_mask(mask: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W) label mask at width x height, nearest neighbour sampled at pixel centres (INTER_NEAREST_EXACT, as PIL
    and scikit-image do; plain INTER_NEAREST is shifted by half a pixel)."""
    if mask.shape[:2] == (height, width):
        return mask
    return cv2.resize(mask, (width, height), interpolation=cv2.INTER_NEAREST_EXACT)


def to_tensor(rgb: np.ndarray, input_size: int) -> Tensor:
    """(H, W, 3) uint8 RGB -> [1, 3, input_size, input_size] normalised float32 (resize_image to the square)."""
    image = resize_image(np.ascontiguousarray(rgb), input_size, input_size)
    if not image.flags.writeable:  # decoded straight from a message buffer: torch wants memory it may write
        image = image.copy()
    x = torch.from_numpy(image).permute(2, 0, 1)[None].float()
    return normalize(x)


MIN_VALID_SHARE = 0.5
"""A depth grid cell is known when at least this share of its pixels have depth (else 0: unknown)."""


def depth_grid_size(input_size: int) -> int:
    """Cells per side of a depth-aware head's depth input: its output grid, twice P3's ceil(S / 8) (stride 4)."""
    return 2 * math.ceil(input_size / 8)


def depth_grid(depth: np.ndarray, input_size: int) -> np.ndarray:
    """(H, W) metres (0 unknown) aligned to the image -> (g, g) float32 mean depth of the known pixels of each cell of
    the square input's output grid (g = depth_grid_size; the image is stretched to the square as to_tensor does),
    0 where fewer than MIN_VALID_SHARE of a cell's pixels are known: averaging unknown pixels in would pull a
    cell's depth towards the camera."""
    g = depth_grid_size(input_size)
    d = np.nan_to_num(np.asarray(depth, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    known = (d > 0).astype(np.float32)
    total = cv2.resize(d * known, (g, g), interpolation=cv2.INTER_AREA)
    share = cv2.resize(known, (g, g), interpolation=cv2.INTER_AREA)
    return np.where(share >= MIN_VALID_SHARE, total / np.maximum(share, 1e-6), 0.0).astype(np.float32)


def depth_tensor(depth: np.ndarray, input_size: int) -> Tensor:
    """depth_grid as the [1, 1, g, g] tensor a depth-aware model takes beside to_tensor's image."""
    return torch.from_numpy(depth_grid(depth, input_size))[None, None]
