"""Feature pyramid: C3-C5 -> P3-P7 (YOLACT): lateral 1x1, top-down bilinear sum, 3x3 smoothing, P6/P7 by stride 2."""

from __future__ import annotations

from torch import Tensor, nn
from torch.nn import functional


class FPN(nn.Module):
    """``forward([C3, C4, C5])`` -> [P3, P4, P5, P6, P7], all with ``channels`` channels."""

    def __init__(self, in_channels: list[int], channels: int) -> None:
        super().__init__()
        self.lateral = nn.ModuleList(nn.Conv2d(c, channels, 1) for c in in_channels)
        self.smooth = nn.ModuleList(nn.Conv2d(channels, channels, 3, padding=1) for _ in in_channels)
        self.down = nn.ModuleList(nn.Conv2d(channels, channels, 3, stride=2, padding=1) for _ in range(2))

    def forward(self, feats: list[Tensor]) -> list[Tensor]:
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
        for down in self.down:
            outs.append(down(outs[-1]))
        return outs
