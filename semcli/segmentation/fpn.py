"""Feature pyramid: C3-C5 -> P3-P7 (YOLACT): lateral 1x1, top-down bilinear sum, 3x3 smoothing, P6/P7 by stride 2."""

from __future__ import annotations

from torch import Tensor, nn
from torch.nn import functional

NORM_GROUPS = 32
"""GroupNorm's group count (Wu & He 2018), capped at the channel count."""


def conv_norm(cin: int, cout: int, kernel: int, stride: int = 1, norm: str = "none") -> nn.Module:
    """A conv with bias, or without bias + GroupNorm when ``norm`` is "group" (no activation)."""
    conv = nn.Conv2d(cin, cout, kernel, stride, padding=kernel // 2, bias=norm == "none")
    if norm == "none":
        return conv
    if norm == "group":
        groups = NORM_GROUPS
        while cout % groups:
            groups //= 2
        return nn.Sequential(conv, nn.GroupNorm(groups, cout))
    raise ValueError(f"unknown norm {norm!r}")


class FPN(nn.Module):
    """``forward([C3, C4, C5])`` -> [P3, P4, P5, P6, P7], all with ``channels`` channels (``extra=False``: P3-P5, for
    a caller that reads no coarser level); ``norm`` applies to the smoothing and downsampling convs."""

    def __init__(self, in_channels: list[int], channels: int, norm: str = "none") -> None:
        super().__init__()
        self.lateral = nn.ModuleList(nn.Conv2d(c, channels, 1) for c in in_channels)
        self.smooth = nn.ModuleList(conv_norm(channels, channels, 3, norm=norm) for _ in in_channels)
        self.down = nn.ModuleList(conv_norm(channels, channels, 3, stride=2, norm=norm) for _ in range(2))

    def forward(self, feats: list[Tensor], extra: bool = True) -> list[Tensor]:
        x: Tensor | None = None
        merged: list[Tensor] = []
        for lateral, c in zip(reversed(self.lateral), reversed(feats), strict=True):
            lat = lateral(c)
            x = (
                lat
                if x is None
                else lat + functional.interpolate(x, size=lat.shape[-2:], mode="bilinear", align_corners=False)
            )
            merged.append(x)
        outs = [functional.relu(smooth(m)) for smooth, m in zip(self.smooth, reversed(merged), strict=True)]
        for down in self.down if extra else ():
            outs.append(down(outs[-1]))
        return outs
