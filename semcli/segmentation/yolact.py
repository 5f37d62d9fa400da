"""YOLACT: backbone -> FPN P3-P7 -> one shared prediction head (classes, box offsets, tanh mask coefficients per
anchor) + a protonet on P3 (prototype masks) + a semantic-segmentation head: YOLACT's auxiliary one for the loss
only, or a dense one whose stuff labels build-map uses (semantic_head.py)."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from semcli.segmentation.backbone import Backbone
from semcli.segmentation.config import ModelConfig, scaled
from semcli.segmentation.fpn import FPN, conv_norm
from semcli.segmentation.semantic_head import DenseSemanticHead

REFERENCE_SIZE = 550
"""YOLACT's anchor scales are given in pixels at this input size."""


def conv_relu(cin: int, cout: int, kernel: int = 3, norm: str = "none") -> nn.Sequential:
    """Conv (+ GroupNorm when ``norm`` is "group") + ReLU: the head and protonet blocks."""
    return nn.Sequential(conv_norm(cin, cout, kernel, norm=norm), nn.ReLU(inplace=True))


def make_priors(
    feature_sizes: list[tuple[int, int]], scales: tuple[float, ...], aspect_ratios: tuple[float, ...]
) -> Tensor:
    """Anchors (cx, cy, w, h normalised to 0..1) in head output order: level, row, column, aspect ratio.

    ``scales`` are anchor sides relative to the image; ratio r gives w = s·√r, h = s/√r (w/h = r).
    """
    priors = []
    for (h, w), s in zip(feature_sizes, scales, strict=True):
        ys, xs = torch.meshgrid((torch.arange(h) + 0.5) / h, (torch.arange(w) + 0.5) / w, indexing="ij")
        for_ratio = [
            torch.stack((xs, ys, torch.full_like(xs, s * math.sqrt(r)), torch.full_like(xs, s / math.sqrt(r))), dim=-1)
            for r in aspect_ratios
        ]
        priors.append(torch.stack(for_ratio, dim=2).reshape(-1, 4))
    return torch.cat(priors, dim=0)


class PredictionHead(nn.Module):
    """Shared across P3-P7: per anchor (C+1) class logits, 4 box offsets and k tanh mask coefficients."""

    def __init__(
        self, channels: int, num_classes: int, num_anchors: int, num_coefs: int, convs: int, norm: str = "none"
    ) -> None:
        super().__init__()
        self.num_anchors, self.num_coefs = num_anchors, num_coefs
        self.upfeature = nn.Sequential(*(conv_relu(channels, channels, norm=norm) for _ in range(convs)))
        self.loc = nn.Conv2d(channels, num_anchors * 4, 3, padding=1)
        self.conf = nn.Conv2d(channels, num_anchors * (num_classes + 1), 3, padding=1)
        self.coef = nn.Conv2d(channels, num_anchors * num_coefs, 3, padding=1)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        x = self.upfeature(x)
        b = x.shape[0]

        def flat(t: Tensor, n: int) -> Tensor:
            return t.permute(0, 2, 3, 1).reshape(b, -1, n)

        num_cls = self.conf.out_channels // self.num_anchors
        return flat(self.loc(x), 4), flat(self.conf(x), num_cls), torch.tanh(flat(self.coef(x), self.num_coefs))


def make_protonet(channels: int, num_prototypes: int, convs: int, norm: str = "none") -> nn.Sequential:
    """3x3 convs on P3, x2 bilinear upsampling, a 3x3 conv, a 1x1 conv to k prototypes (ReLU throughout; ``norm``
    applies to the 3x3 convs, never to the prototypes themselves)."""
    return nn.Sequential(
        *(conv_relu(channels, channels, norm=norm) for _ in range(convs)),
        nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
        conv_relu(channels, channels, norm=norm),
        conv_relu(channels, num_prototypes, 1),
    )


def _remap_conv(old: nn.Conv2d, groups: int, sources: list[int | None]) -> nn.Conv2d:
    """New conv whose output channel (g, j) copies old channel (g, sources[j]), or is freshly initialised."""
    old_per_group = old.out_channels // groups
    new = nn.Conv2d(old.in_channels, groups * len(sources), old.kernel_size, padding=old.padding)
    new = new.to(old.weight.device)
    with torch.no_grad():
        ow, nw = old.weight.view(groups, old_per_group, -1), new.weight.view(groups, len(sources), -1)
        ob, nb = old.bias.view(groups, old_per_group), new.bias.view(groups, len(sources))
        for j, src in enumerate(sources):
            if src is not None:
                nw[:, j] = ow[:, src]
                nb[:, j] = ob[:, src]
    return new


class Yolact(nn.Module):
    """The full network; ``forward`` returns loc [B, A, 4], conf [B, A, C+1], coef [B, A, k], proto [B, h, w, k],
    priors [A, 4] and ``segm``: the auxiliary head's per-class logits at P3 in training only, or the dense head's
    C+1 logits at stride 4 always; ``depth`` [B, 1, g, g] (g = preprocess.depth_grid_size(S); depth_tensor), with
    a gravity-aware head [B, 1 + GRAVITY_FEATURES, g, g], reaches a depth-aware dense head and nothing else. With a
    dense head, ``instances=False`` returns its ``segm`` alone: the prediction head, protonet and P6/P7 are not run (the
    shipped model at 320 px, 2 threads, `make bench`'s test_shipped_network_with_and_without_instances: 25.6 ->
    16.4-18.3 ms, post-processing included), for a caller that paints no mask."""

    def __init__(self, cfg: ModelConfig, num_classes: int) -> None:
        super().__init__()
        self.cfg, self.num_classes = cfg, num_classes
        channels = scaled(cfg.fpn_channels, cfg.width_multiplier)
        self.backbone = Backbone(cfg)
        self.fpn = FPN(self.backbone.out_channels, channels, cfg.head_norm)
        self.num_anchors = len(cfg.aspect_ratios)
        self.head = PredictionHead(
            channels, num_classes, self.num_anchors, cfg.num_prototypes, cfg.head_convs, cfg.head_norm
        )
        self.protonet = make_protonet(channels, cfg.num_prototypes, cfg.proto_convs, cfg.head_norm)
        self.dense_semantic = cfg.semantic_head.convs > 0
        self.semantic: nn.Module = (
            DenseSemanticHead(channels, cfg.semantic_head, num_classes, cfg.head_norm)
            if self.dense_semantic
            else nn.Conv2d(channels, num_classes, 1)
        )
        self._priors: dict[tuple[tuple[tuple[int, int], ...], torch.device], Tensor] = {}

    def priors(self, feature_sizes: list[tuple[int, int]], device: torch.device) -> Tensor:
        """Anchors for these pyramid sizes (cached)."""
        key = (tuple(feature_sizes), device)
        if key not in self._priors:
            scales = tuple(s / REFERENCE_SIZE for s in self.cfg.anchor_scales)
            self._priors[key] = make_priors(feature_sizes, scales, self.cfg.aspect_ratios).to(device)
        return self._priors[key]

    def forward(self, images: Tensor, depth: Tensor | None = None, instances: bool = True) -> dict[str, Tensor]:
        dense_only = self.dense_semantic and not instances
        pyramid = self.fpn(self.backbone(images), extra=not dense_only)
        if dense_only:
            return {"segm": self.semantic(pyramid, depth)}
        outs = [self.head(p) for p in pyramid]
        preds = {
            "loc": torch.cat([o[0] for o in outs], dim=1),
            "conf": torch.cat([o[1] for o in outs], dim=1),
            "coef": torch.cat([o[2] for o in outs], dim=1),
            "proto": self.protonet(pyramid[0]).permute(0, 2, 3, 1).contiguous(),
            "priors": self.priors([tuple(p.shape[-2:]) for p in pyramid], images.device),
        }
        if self.dense_semantic:
            preds["segm"] = self.semantic(pyramid, depth)
        elif self.training:
            preds["segm"] = self.semantic(pyramid[0])
        return preds

    def remap_classes(self, old_names: list[str], new_names: list[str]) -> None:
        """Switch to a new class list (finetuning): classes in both keep their head weights, others start fresh."""
        if len(old_names) != self.num_classes:
            raise ValueError(f"model has {self.num_classes} classes, got {len(old_names)} old names")
        index = {name: i for i, name in enumerate(old_names)}
        kept = [index.get(name) for name in new_names]
        self.head.conf = _remap_conv(
            self.head.conf, self.num_anchors, [0, *(None if k is None else k + 1 for k in kept)]
        )
        if self.dense_semantic:
            self.semantic.classify = _remap_conv(
                self.semantic.classify, 1, [0, *(None if k is None else k + 1 for k in kept)]
            )
        else:
            self.semantic = _remap_conv(self.semantic, 1, kept)
        self.num_classes = len(new_names)


def build_model(cfg: ModelConfig, num_classes: int) -> Yolact:
    """A freshly initialised YOLACT for ``num_classes`` foreground classes."""
    return Yolact(cfg, num_classes)
