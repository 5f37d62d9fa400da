"""The Res2Net unit's equations with hand-set weights, and backbone sizes against the published architectures."""

from __future__ import annotations

import pytest
import torch
from torch import nn
from torch.nn import functional

from semcli.segmentation.backbone import Backbone, HierarchicalConv
from semcli.segmentation.config import BackboneConfig, ModelConfig


def _set_scaled_identity(unit: HierarchicalConv, gain: float) -> None:
    """Every fi becomes x -> gain * x (Dirac 3x3 kernel, BatchNorm an exact identity in eval mode)."""
    for block in unit.convs:
        conv, bn = block[0], block[1]
        with torch.no_grad():
            nn.init.dirac_(conv.weight)
            conv.weight.mul_(gain)
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0)
            bn.weight.fill_(1.0)
            bn.bias.zero_()
        bn.eps = 0.0
    unit.eval()


def test_hierarchical_equations_with_identity_convs() -> None:
    width = 3
    unit = HierarchicalConv(width, scale=4)
    _set_scaled_identity(unit, gain=2.0)
    x = torch.rand(2, 4 * width, 5, 6)  # positive, so the ReLUs pass everything
    q0, q1, q2, q3 = torch.split(x, width, dim=1)
    y1 = 2 * q1
    y2 = 2 * (q2 + y1)
    y3 = 2 * (q3 + y2)
    with torch.no_grad():
        out = unit(x)
    assert torch.allclose(out, torch.cat([q0, y1, y2, y3], dim=1), atol=1e-6)
    assert torch.allclose(out[:, 3 * width :], 2 * q3 + 4 * q2 + 8 * q1, atol=1e-5)


def test_first_group_passes_untouched_and_groups_only_see_earlier_ones() -> None:
    torch.manual_seed(0)
    width = 4
    unit = HierarchicalConv(width, scale=4).eval()
    x = torch.randn(1, 4 * width, 7, 7)
    with torch.no_grad():
        out = unit(x)
        assert torch.equal(out[:, :width], x[:, :width])
        changed = x.clone()
        changed[:, 3 * width :] += 1.0  # Q3 feeds only y3
        out2 = unit(changed)
    assert torch.equal(out2[:, : 3 * width], out[:, : 3 * width])
    assert not torch.allclose(out2[:, 3 * width :], out[:, 3 * width :])


def test_strided_unit_pools_first_group_and_convolves_the_others_alone() -> None:
    width = 2
    unit = HierarchicalConv(width, scale=3, stride=2)
    _set_scaled_identity(unit, gain=1.0)
    x = torch.rand(1, 3 * width, 8, 8)
    with torch.no_grad():
        out = unit(x)
    q0, q1, q2 = torch.split(x, width, dim=1)
    pooled = functional.avg_pool2d(q0, 3, 2, 1)
    assert torch.allclose(out, torch.cat([pooled, q1[..., ::2, ::2], q2[..., ::2, ::2]], dim=1), atol=1e-6)


@pytest.mark.parametrize(
    ("backbone", "published_millions"),
    [
        # torchvision resnet50: 25,557,032 parameters incl. the 2048x1000 classifier (2,049,000).
        (BackboneConfig(kind="resnet"), 25.557),
        # Res2Net-50 26w x 4s: 25.70M in Gao et al. (TPAMI 2019), Table 1, incl. the classifier.
        (BackboneConfig(kind="res2net", base_width=26, scale=4), 25.70),
    ],
)
def test_backbone_sizes_match_the_published_networks(backbone: BackboneConfig, published_millions: float) -> None:
    model = Backbone(ModelConfig(name="t", backbone=backbone))
    params = sum(p.numel() for p in model.parameters()) + 2048 * 1000 + 1000
    assert params / 1e6 == pytest.approx(published_millions, abs=0.01)
    assert model.out_channels == [512, 1024, 2048]
    with torch.no_grad():
        c3, c4, c5 = model.eval()(torch.zeros(1, 3, 64, 64))
    assert c3.shape == (1, 512, 8, 8)
    assert c4.shape == (1, 1024, 4, 4)
    assert c5.shape == (1, 2048, 2, 2)


def test_width_multiplier_and_depth_shrink_the_backbone() -> None:
    cfg = ModelConfig(name="t", width_multiplier=0.25, backbone=BackboneConfig(kind="res2net", layers=(1, 1, 1, 1)))
    model = Backbone(cfg)
    assert model.out_channels == [128, 256, 512]
    assert sum(isinstance(m, HierarchicalConv) for m in model.modules()) == 4
