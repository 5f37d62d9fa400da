"""The dense semantic head: P3-P5 -> softmax logits over background + classes at stride 4, the labels of the
"stuff" (ground, stairs, background) whose regions instance masks cover only in part (Panoptic FPN's idea)."""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional

from semcli.segmentation.config import SemanticHeadConfig
from semcli.segmentation.depth_guided import depth_guided_class_image
from semcli.segmentation.fpn import conv_norm

LEVELS = 3
"""Pyramid levels the head reads (P3, P4, P5): P4 and P5 give the context a 40x40 P3 lacks on a staircase."""


class DenseSemanticHead(nn.Module):
    """P4 and P5 upsampled to P3 and concatenated, ``convs`` 3x3 conv + norm + ReLU, a 1x1 conv to C+1 logits
    (0 background), upsampled x2 (stride 4)."""

    def __init__(self, fpn_channels: int, cfg: SemanticHeadConfig, num_classes: int, norm: str) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        cin = LEVELS * fpn_channels
        for _ in range(cfg.convs):
            layers += [conv_norm(cin, cfg.channels, 3, norm=norm), nn.ReLU(inplace=True)]
            cin = cfg.channels
        self.body = nn.Sequential(*layers)
        self.classify = nn.Conv2d(cin, num_classes + 1, 1)

    def forward(self, pyramid: list[Tensor]) -> Tensor:
        size = pyramid[0].shape[-2:]
        levels = [pyramid[0]] + [
            functional.interpolate(p, size=size, mode="bilinear", align_corners=False) for p in pyramid[1:LEVELS]
        ]
        logits = self.classify(self.body(torch.cat(levels, dim=1)))
        return functional.interpolate(logits, scale_factor=2, mode="bilinear", align_corners=False)


def class_targets(masks: Tensor, labels: Tensor, size: tuple[int, int]) -> Tensor:
    """(h, w) int64 class ids (0 background, label + 1) of one image's GT masks [N, S, S] at ``size``: where masks
    overlap the later one wins (the data set's annotation order; semantic.ground_truth_class_image sorts by id, the
    same order in files semcli writes), nearest sampling."""
    if masks.shape[0] == 0:
        return torch.zeros(size, dtype=torch.long, device=masks.device)
    order = torch.arange(1, masks.shape[0] + 1, device=masks.device).view(-1, 1, 1)
    last = ((masks > 0.5) * order).amax(dim=0)  # 1-based index of the last mask over each pixel, 0 none
    ids = torch.cat([labels.new_zeros(1), labels + 1])[last]
    return functional.interpolate(ids[None, None].float(), size=size, mode="nearest-exact")[0, 0].long()


def dense_class_image(
    logits: Tensor, shape: tuple[int, int], depth: np.ndarray | None = None, depth_guide: float = 0.0
) -> np.ndarray:
    """(H, W) uint8 argmax of one image's logits [C+1, h, w] resized to the image (the network input is the image
    stretched to a square, so a plain resize maps it back): bilinearly, or with ``depth`` ((H, W) metres, aligned
    to the image) and ``depth_guide`` > 0 guided by it (depth_guided.py). OpenCV's resize (half-pixel centres, as
    torch's align_corners=False) on channels-last logits: 848x480 in a few ms, where torch's takes ~75 ms."""
    channels_last = np.ascontiguousarray(logits.float().permute(1, 2, 0).cpu().numpy())
    if depth is not None and depth_guide > 0 and depth.shape == tuple(shape):
        return depth_guided_class_image(channels_last, depth, depth_guide)
    up = cv2.resize(channels_last, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    return up.reshape(shape[0], shape[1], -1).argmax(axis=2).astype(np.uint8)
