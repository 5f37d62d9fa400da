"""The dense semantic head: P3-P5 -> softmax logits over background + classes at stride 4, the labels of the
"stuff" (ground, stairs, background) whose regions instance masks cover only in part (Panoptic FPN's idea); with
``depth_inputs`` it also reads the aligned depth, where treads and risers differ even when they look alike, and with
``gravity_inputs`` which way is up, where a wall facing the camera stops looking like a riser; with ``context`` the
whole image, where a door panel is told from the wall by its frame."""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional

from semcli.segmentation.config import SemanticHeadConfig
from semcli.segmentation.depth_guided import depth_guided_class_image
from semcli.segmentation.fpn import conv_norm
from semcli.segmentation.preprocess import GRAVITY_FEATURES

LEVELS = 3
"""Pyramid levels the head reads (P3, P4, P5): P4 and P5 give the context a 40x40 P3 lacks on a staircase."""
DEPTH_FEATURES = 4
"""Per cell of the stride-4 depth grid: known (0/1), inverse depth (1/m), and the x and y slopes of ln z."""
DEPTH_CHANNELS = 32
"""Channels of the depth branch's output at P3, joined to the pyramid features."""
SLOPE_SCALE = 10.0
"""ln z slopes per grid cell are a few hundredths on a floor; scaled to about unit range, clamped at ±3 (edges)."""
CONTEXT_CHANNELS = 64
"""Channels of the context branch (two 3x3 convs on P5), joined to the pyramid features with their image mean."""


def depth_features(depth: Tensor) -> Tensor:
    """[B, 1, h, w] metres (0 unknown) -> [B, DEPTH_FEATURES, h, w]: known, 1/z, and the central differences of ln z
    along x and y (0 where the cell or a neighbour is unknown). Slopes of ln z do not change with the scene's scale:
    a tread seen from above has a steady slope along y, a riser facing the camera almost none."""
    known = (depth > 0).to(depth.dtype)
    log_z = torch.log(depth.clamp(min=1e-3)) * known

    def slope(dim: int) -> Tensor:
        pad = (1, 1, 0, 0) if dim == 3 else (0, 0, 1, 1)
        z, k = functional.pad(log_z, pad), functional.pad(known, pad)
        n = depth.shape[dim]
        ahead, behind = z.narrow(dim, 2, n), z.narrow(dim, 0, n)
        both = k.narrow(dim, 2, n) * k.narrow(dim, 0, n) * known
        return (SLOPE_SCALE * (ahead - behind) / 2 * both).clamp(-3.0, 3.0)

    return torch.cat([known, known / depth.clamp(min=1e-3), slope(3), slope(2)], dim=1)


class DenseSemanticHead(nn.Module):
    """P4 and P5 upsampled to P3 and concatenated (with ``depth_inputs`` also the depth branch: depth_features at
    stride 4, a 3x3 conv, a strided 3x3 conv to P3; with ``context`` two 3x3 conv + norm + ReLU on P5, upsampled,
    and their mean over the image), ``convs`` 3x3 conv + norm + ReLU, a 1x1 conv to C+1 logits (0 background),
    upsampled x2 (stride 4). The head's three convs join 7 cells of P3 (56 px of 320; the features themselves reach
    farther); the context branch's 5 cells of P5 join half the image and its mean all of it, on a sixteenth of P3's
    cells."""

    def __init__(self, fpn_channels: int, cfg: SemanticHeadConfig, num_classes: int, norm: str) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        cin = LEVELS * fpn_channels
        self.depth: nn.Module | None = None
        self.input_channels = 1 + GRAVITY_FEATURES * cfg.gravity_inputs
        if cfg.depth_inputs:
            self.depth = nn.Sequential(
                nn.Conv2d(DEPTH_FEATURES + self.input_channels - 1, DEPTH_CHANNELS // 2, 3, padding=1),
                nn.ReLU(inplace=True),
                nn.Conv2d(DEPTH_CHANNELS // 2, DEPTH_CHANNELS, 3, stride=2, padding=1),
                nn.ReLU(inplace=True),
            )
            cin += DEPTH_CHANNELS
        self.context: nn.Module | None = None
        if cfg.context:
            self.context = nn.Sequential(
                conv_norm(fpn_channels, CONTEXT_CHANNELS, 3, norm=norm),
                nn.ReLU(inplace=True),
                conv_norm(CONTEXT_CHANNELS, CONTEXT_CHANNELS, 3, norm=norm),
                nn.ReLU(inplace=True),
            )
            cin += 2 * CONTEXT_CHANNELS
        for _ in range(cfg.convs):
            layers += [conv_norm(cin, cfg.channels, 3, norm=norm), nn.ReLU(inplace=True)]
            cin = cfg.channels
        self.body = nn.Sequential(*layers)
        self.classify = nn.Conv2d(cin, num_classes + 1, 1)

    def forward(self, pyramid: list[Tensor], depth: Tensor | None = None) -> Tensor:
        """Logits [B, C+1, 2h, 2w] of P3's h x w; ``depth`` [B, 1, 2h, 2w] metres (preprocess.depth_grid), with
        ``gravity_inputs`` followed by preprocess.gravity_grid's channels, read only with ``depth_inputs`` (None
        there: unknown everywhere)."""
        size = pyramid[0].shape[-2:]
        levels = [pyramid[0]] + [
            functional.interpolate(p, size=size, mode="bilinear", align_corners=False) for p in pyramid[1:LEVELS]
        ]
        if self.depth is not None:
            b, (h, w) = pyramid[0].shape[0], size
            if depth is None:
                depth = pyramid[0].new_zeros((b, self.input_channels, 2 * h, 2 * w))
            depth = depth.float()  # 1/z and ln z in float32, also under AMP
            features = torch.cat([depth_features(depth[:, :1]), depth[:, 1:]], dim=1).to(pyramid[0])
            levels.append(self.depth(features))
        if self.context is not None:
            context = self.context(pyramid[LEVELS - 1])
            levels.append(functional.interpolate(context, size=size, mode="bilinear", align_corners=False))
            levels.append(context.mean(dim=(2, 3), keepdim=True).expand(-1, -1, *size))
        logits = self.classify(self.body(torch.cat(levels, dim=1)))
        return functional.interpolate(logits, scale_factor=2, mode="bilinear", align_corners=False)


def with_zero_input_channels(state: dict[str, Tensor], target: dict[str, Tensor]) -> dict[str, Tensor]:
    """A checkpoint's model state for a head that reads more inputs (gravity channels after the depth branch's,
    the context branch after the pyramid's): each weight with fewer input channels (dim 1) than ``target``'s gets
    zero weights for the new ones, so the head starts as the checkpoint's exactly, whatever the new inputs hold,
    and training learns only what they add. Weights ``target`` has and the state lacks (a new branch) are left
    out, for the model to keep its own."""
    out = dict(state)
    for key, weight in state.items():
        want = target.get(key)
        if want is None or want.dim() < 2 or want.shape == weight.shape:
            continue
        if want.shape[0] != weight.shape[0] or want.shape[2:] != weight.shape[2:] or want.shape[1] < weight.shape[1]:
            continue  # not a widened input: load_state_dict refuses the mismatch
        zeros = weight.new_zeros((weight.shape[0], want.shape[1] - weight.shape[1], *weight.shape[2:]))
        out[key] = torch.cat([weight, zeros], dim=1)
    return out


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


def _channels_last(logits: Tensor) -> np.ndarray:
    """(h, w, C+1) contiguous float32 numpy copy of one image's logits [C+1, h, w]."""
    return np.ascontiguousarray(logits.float().permute(1, 2, 0).cpu().numpy())


def _upsampled_logits(logits: Tensor, shape: tuple[int, int]) -> np.ndarray:
    """(H, W, C+1) float32 logits of one image [C+1, h, w] bilinearly resized to the image (the network input is the
    image stretched to a square, so a plain resize maps it back). OpenCV's resize (half-pixel centres, as torch's
    align_corners=False) on channels-last logits: 848x480 in a few ms, where torch's takes ~75 ms."""
    up = cv2.resize(_channels_last(logits), (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    return up.reshape(shape[0], shape[1], -1)


def dense_class_image(
    logits: Tensor, shape: tuple[int, int], depth: np.ndarray | None = None, depth_guide: float = 0.0
) -> np.ndarray:
    """(H, W) uint8 argmax of one image's logits [C+1, h, w] resized to the image: bilinearly, or with ``depth``
    ((H, W) metres, aligned to the image) and ``depth_guide`` > 0 guided by it (depth_guided.py)."""
    if depth is not None and depth_guide > 0 and depth.shape == tuple(shape):
        return depth_guided_class_image(_channels_last(logits), depth, depth_guide)
    return _upsampled_logits(logits, shape).argmax(axis=2).astype(np.uint8)


def class_probabilities(logits: Tensor, shape: tuple[int, int]) -> np.ndarray:
    """(H, W, C+1) float32 softmax probabilities of each class (background first, as the logits' channels) at each
    pixel, from one image's logits [C+1, h, w] bilinearly resized to the image."""
    up = _upsampled_logits(logits, shape)
    up -= up.max(axis=2, keepdims=True)
    np.exp(up, out=up)
    up /= up.sum(axis=2, keepdims=True)
    return up
