"""ResNet (YOLACT's baseline) and Res2Net bottleneck backbones returning the stride-8/16/32 maps C3, C4, C5.

Res2Net replaces the bottleneck's 3x3 conv by the hierarchical unit Conv2d*: the input channels are split into
``scale`` groups Q0..Q(k-1); y0 = Q0, y1 = f1(Q1), yi = fi(Qi + y(i-1)); the concatenation goes into the 1x1 conv.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from semcli.segmentation.config import ModelConfig, scaled

EXPANSION = 4
STAGE_PLANES = (64, 128, 256, 512)


def conv_bn(cin: int, cout: int, kernel: int, stride: int = 1, relu: bool = True) -> nn.Sequential:
    """Conv (no bias) + BatchNorm (+ ReLU): the backbone's building block."""
    layers: list[nn.Module] = [
        nn.Conv2d(cin, cout, kernel, stride, kernel // 2, bias=False),
        nn.BatchNorm2d(cout),
    ]
    if relu:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class HierarchicalConv(nn.Module):
    """Conv2d*: split, y0 = Q0, y1 = f1(Q1), yi = fi(Qi + y(i-1)), concatenate; fi = 3x3 conv + BN + ReLU.

    A strided unit cannot add y(i-1) (already downsampled) to Qi, so, as in the Res2Net reference ("stage"
    blocks), it uses yi = fi(Qi) and y0 = avgpool(Q0).
    """

    def __init__(self, width: int, scale: int, stride: int = 1) -> None:
        super().__init__()
        self.width, self.scale, self.stride = width, scale, stride
        self.convs = nn.ModuleList(conv_bn(width, width, 3, stride) for _ in range(scale - 1))
        self.pool = nn.AvgPool2d(3, stride, 1) if stride > 1 else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        q = torch.split(x, self.width, dim=1)
        ys = [self.pool(q[0])]
        prev: Tensor | None = None
        for i, conv in enumerate(self.convs, start=1):
            inp = q[i] if prev is None or self.stride > 1 else q[i] + prev
            prev = conv(inp)
            ys.append(prev)
        return torch.cat(ys, dim=1)


class Bottleneck(nn.Module):
    """1x1 reduce, 3x3 (ResNet) or Conv2d* (Res2Net), 1x1 expand, residual add (stride in the 3x3 part)."""

    def __init__(self, cin: int, planes: int, stride: int, cfg: ModelConfig) -> None:
        super().__init__()
        bb = cfg.backbone
        cout = planes * EXPANSION
        if bb.kind == "res2net":
            width = max(1, planes * bb.base_width // 64)
            inner = width * bb.scale
            middle: nn.Module = HierarchicalConv(width, bb.scale, stride)
        else:
            inner = planes
            middle = conv_bn(inner, inner, 3, stride)
        self.reduce = conv_bn(cin, inner, 1)
        self.middle = middle
        self.expand = conv_bn(inner, cout, 1, relu=False)
        nn.init.zeros_(self.expand[1].weight)  # residual branch starts at zero: stable training from scratch
        self.shortcut = nn.Identity() if stride == 1 and cin == cout else conv_bn(cin, cout, 1, stride, relu=False)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        return self.relu(self.expand(self.middle(self.reduce(x))) + self.shortcut(x))


class Backbone(nn.Module):
    """7x7 stem + max-pool, then four bottleneck stages; ``forward`` returns [C3, C4, C5]."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        wm = cfg.width_multiplier
        stem = scaled(64, wm)
        self.stem = nn.Sequential(conv_bn(3, stem, 7, 2), nn.MaxPool2d(3, 2, 1))
        stages: list[nn.Module] = []
        cin = stem
        for i, (planes, blocks) in enumerate(zip(STAGE_PLANES, cfg.backbone.layers, strict=True)):
            width = scaled(planes, wm)
            layer = []
            for b in range(blocks):
                layer.append(Bottleneck(cin, width, 2 if b == 0 and i > 0 else 1, cfg))
                cin = width * EXPANSION
            stages.append(nn.Sequential(*layer))
        self.stages = nn.ModuleList(stages)
        self.out_channels = [scaled(p, wm) * EXPANSION for p in STAGE_PLANES[1:]]

    def forward(self, x: Tensor) -> list[Tensor]:
        x = self.stem(x)
        outs = []
        for stage in self.stages:
            x = stage(x)
            outs.append(x)
        return outs[1:]
