"""The lite ResNet baseline of docs/backbone_comparison.md: a plain-bottleneck backbone at the lite Res2Net's budget."""

from __future__ import annotations

from semcli.segmentation.complexity import count_parameters
from semcli.segmentation.config import load_model_config
from semcli.segmentation.yolact import build_model


def conv_bn_params(cin: int, cout: int, kernel: int) -> int:
    """Weights of a bias-free conv plus its BatchNorm's scale and shift."""
    return cin * cout * kernel * kernel + 2 * cout


def resnet_backbone_params(stem: int, planes: list[int], blocks: list[int]) -> int:
    """ResNet bottleneck backbone parameters counted by hand: 1x1 reduce, 3x3, 1x1 expand (x4), 1x1 projection."""
    total, cin = conv_bn_params(3, stem, 7), stem
    for p, n in zip(planes, blocks, strict=True):
        for _ in range(n):
            total += conv_bn_params(cin, p, 1) + conv_bn_params(p, p, 3) + conv_bn_params(p, 4 * p, 1)
            if cin != 4 * p:
                total += conv_bn_params(cin, 4 * p, 1)
            cin = 4 * p
    return total


def test_resnet_lite_is_a_plain_bottleneck_backbone_of_the_expected_widths() -> None:
    model = build_model(load_model_config("yolact_resnet_lite"), num_classes=4)
    expected = resnet_backbone_params(16, [16, 32, 64, 124], [1, 1, 2, 1])
    assert sum(p.numel() for p in model.backbone.parameters()) == expected


def test_resnet_lite_matches_the_res2net_lite_parameter_budget_within_one_percent() -> None:
    res2net = count_parameters(build_model(load_model_config("yolact_res2net_lite"), num_classes=4))
    resnet = count_parameters(build_model(load_model_config("yolact_resnet_lite"), num_classes=4))
    assert abs(resnet - res2net) / res2net < 0.01
    assert resnet <= res2net  # the baseline is not given more capacity than the paper's backbone
