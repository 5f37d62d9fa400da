"""Depth-guided upsampling of the dense head's labels: a class edge between two head samples lands on the depth
edge instead of midway, a pixel unlike every sample falls back to the spatial weights, and without depth (or with
depth_guide 0) the class image is the bilinear one."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from semcli.segmentation.depth_guided import depth_guided_class_image
from semcli.segmentation.semantic_head import dense_class_image

STRIDE = 8
"""Image pixels per head sample in both axes (64x48 image, 8x6 samples, sample j centred at 8j + 3.5)."""


def _scene(edge: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Logits (6, 8, 3) labelling each sample by the class at its centre, depth and the true class image of a near
    object (class 1, 1 m) left of column ``edge`` in front of a far wall (class 2, 3 m)."""
    rows, cols = 6 * STRIDE, 8 * STRIDE
    x = np.arange(cols)
    truth = np.broadcast_to(np.where(x < edge, 1, 2), (rows, cols)).astype(np.uint8)
    depth = np.broadcast_to(np.where(x < edge, 1.0, 3.0), (rows, cols)).astype(np.float32)
    centres = np.arange(8) * STRIDE + 3.5
    logits = np.zeros((6, 8, 3), np.float32)
    logits[:, :, 0] = -2.0
    logits[:, :, 1] = np.where(centres < edge, 4.0, 0.0)
    logits[:, :, 2] = np.where(centres < edge, 0.0, 4.0)
    return logits, depth, truth


def test_a_class_edge_between_two_samples_follows_the_depth_edge() -> None:
    """Samples 3 (centre 27.5, near) and 4 (35.5, far), depth edge at 29: bilinear interpolation puts the edge
    midway (31.5), labelling columns 29-31 of the wall with the object; guided, every pixel gets its surface's class."""
    logits, depth, truth = _scene(edge=29)
    guided = depth_guided_class_image(logits, depth, 0.05)
    np.testing.assert_array_equal(guided, truth)
    bilinear = dense_class_image(torch.from_numpy(logits).permute(2, 0, 1), truth.shape)
    assert np.array_equal(np.unique(np.nonzero(bilinear != truth)[1]), [29, 30, 31])


def test_without_depth_or_guide_the_class_image_is_the_bilinear_one() -> None:
    logits, depth, truth = _scene(edge=29)
    chw = torch.from_numpy(logits).permute(2, 0, 1)
    bilinear = dense_class_image(chw, truth.shape)
    for args in ((None, 0.05), (depth, 0.0), (depth[:, :-1], 0.05)):  # no depth, guide off, another size
        np.testing.assert_array_equal(dense_class_image(chw, truth.shape, *args), bilinear)


def test_unknown_depth_and_a_pixel_unlike_every_sample_take_the_spatial_weights() -> None:
    """Depth 0 everywhere: no depth factor, the edge midway (31/32) as the spatial kernel is symmetric. A pixel at 9 m
    among 1 and 3 m samples (every depth weight ~0) gets the same class as with its depth unknown."""
    logits, depth, _ = _scene(edge=29)
    unknown = depth_guided_class_image(logits, np.zeros_like(depth), 0.05)
    row = unknown[20]
    assert (row[:32] == 1).all() and (row[32:] == 2).all()
    odd = depth.copy()
    odd[20, 30] = 9.0
    ref = depth.copy()
    ref[20, 30] = 0.0
    assert depth_guided_class_image(logits, odd, 0.05)[20, 30] == depth_guided_class_image(logits, ref, 0.05)[20, 30]
    with pytest.raises(ValueError, match="relative depth scale"):
        depth_guided_class_image(logits, depth, 0.0)
