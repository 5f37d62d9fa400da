"""Image preprocessing shared by training and inference: OpenCV resizing (images and masks), square resize to the
input size, ImageNet normalisation."""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch
from torch import Tensor

from semcli.geometry import CameraIntrinsics, unit_vector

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


def depth_tensor(
    depth: np.ndarray,
    input_size: int,
    gravity: bool = False,
    up: np.ndarray | None = None,
    camera: CameraIntrinsics | None = None,
) -> Tensor:
    """depth_grid as the [1, C, g, g] tensor a depth-aware model takes beside to_tensor's image (depth_input's
    channels of ``up`` and the image's ``camera``)."""
    return torch.from_numpy(depth_input(depth_grid(depth, input_size), gravity, up, camera))[None]


def depth_input(grid: np.ndarray, gravity: bool, up: np.ndarray | None, camera: CameraIntrinsics | None) -> np.ndarray:
    """A depth grid as a depth-aware head's (1, g, g) input; with ``gravity`` (a gravity-aware head)
    (1 + GRAVITY_FEATURES, g, g), gravity_grid's channels after the depth."""
    if not gravity:
        return grid[None]
    return np.concatenate([grid[None], gravity_grid(grid, up, camera)])


GRAVITY_FEATURES = 4
"""Channels gravity_grid adds to a gravity-aware head's depth input: known, height along up (m), |normal · up|,
normal known."""
NORMAL_SPAN = 2
"""Cells either side of a cell whose points give its normal: wider than the neighbours, so that the depth noise
of one cell (1% at 2 m is about a cell's width) does not swamp the surface's slope."""
HEIGHT_LIMIT = 3.0
"""Heights above the camera are clamped to ±HEIGHT_LIMIT m (the head sees a room, not a building)."""


def gravity_grid(grid: np.ndarray, up: np.ndarray | None, camera: CameraIntrinsics | None) -> np.ndarray:
    """(GRAVITY_FEATURES, g, g) float32 from a depth grid (depth_grid of an image seen by ``camera``) and ``up``,
    the unit vector against gravity in the camera frame: where a cell's depth is known, its height along up relative
    to the camera, and how horizontal its surface is (|n · up| of the normal of the points NORMAL_SPAN cells either
    side; floors and treads 1, risers, walls and doors 0). All zeros where ``up`` or ``camera`` is None (no pose)
    or ``up`` is not a finite non-zero vector: the head then reads the depth alone. A normal whose points span an
    occlusion edge mixes two surfaces (known, its value arbitrary), in training as at inference."""
    g = grid.shape[0]
    out = np.zeros((GRAVITY_FEATURES, g, g), np.float32)
    up = unit_vector(up)
    if up is None or camera is None:
        return out
    centres = np.arange(g, dtype=np.float64) + 0.5  # cell centres in image pixels (the grid stretches the image)
    rx, ry = camera.ray_x(centres * camera.width / g - 0.5), camera.ray_y(centres * camera.height / g - 0.5)
    z = grid.astype(np.float64)
    points = np.stack([rx[None, :] * z, ry[:, None] * z, z], axis=-1)
    known = z > 0
    out[0] = known
    out[1] = np.where(known, np.clip(points @ up, -HEIGHT_LIMIT, HEIGHT_LIMIT), 0.0)
    s = NORMAL_SPAN
    inner = (slice(s, g - s), slice(s, g - s))
    along_x = points[s:-s, 2 * s :] - points[s:-s, : -2 * s]
    along_y = points[2 * s :, s:-s] - points[: -2 * s, s:-s]
    normal = np.cross(along_x, along_y)
    length = np.linalg.norm(normal, axis=-1)
    both = known[inner] & known[s:-s, 2 * s :] & known[s:-s, : -2 * s] & known[2 * s :, s:-s] & known[: -2 * s, s:-s]
    both &= length > 0
    out[2][inner] = np.where(both, np.abs(normal @ up) / np.maximum(length, 1e-12), 0.0)
    out[3][inner] = both
    return out
