"""Image preprocessing shared by training and inference: square resize to the input size, ImageNet normalisation."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor
from torch.nn import functional

MEAN = (123.675, 116.28, 103.53)
"""ImageNet per-channel mean, RGB order, on the 0..255 scale."""
STD = (58.395, 57.12, 57.375)
"""ImageNet per-channel standard deviation, RGB order, on the 0..255 scale."""


def normalize(images: Tensor) -> Tensor:
    """[B, 3, H, W] float RGB on 0..255 -> normalised network input."""
    mean = torch.tensor(MEAN, dtype=images.dtype, device=images.device).view(1, 3, 1, 1)
    std = torch.tensor(STD, dtype=images.dtype, device=images.device).view(1, 3, 1, 1)
    return (images - mean) / std


def to_tensor(rgb: np.ndarray, input_size: int) -> Tensor:
    """(H, W, 3) uint8 RGB -> [1, 3, input_size, input_size] normalised float32 (bilinear, antialiased resize)."""
    if not rgb.flags.writeable:  # decoded straight from a message buffer: torch wants memory it may write
        rgb = rgb.copy()
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float()
    if x.shape[-2:] != (input_size, input_size):
        x = functional.interpolate(
            x, size=(input_size, input_size), mode="bilinear", align_corners=False, antialias=True
        )
    return normalize(x)
