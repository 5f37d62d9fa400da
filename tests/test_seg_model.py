"""YOLACT output shapes per config, anchors, class remapping, config validation and the cost counters."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from torch import nn

from semcli.errors import InputError
from semcli.segmentation.complexity import count_macs, count_parameters
from semcli.segmentation.config import load_model_config, model_config_from_dict
from semcli.segmentation.yolact import build_model, make_priors

CONFIGS = ["yolact_r50", "yolact_res2net50", "yolact_res2net_lite"]


@pytest.mark.parametrize("name", CONFIGS)
def test_output_shapes_at_a_small_input(name: str) -> None:
    cfg = load_model_config(name)
    model = build_model(cfg, num_classes=4)
    images = torch.zeros(2, 3, 128, 128)
    # P3..P7 at strides 8..128: 16, 8, 4, 2, 1 cells a side, 3 anchors each
    anchors = 3 * (16**2 + 8**2 + 4**2 + 2**2 + 1)
    with torch.no_grad():
        out = model.train()(images)
        assert out["loc"].shape == (2, anchors, 4)
        assert out["conf"].shape == (2, anchors, 5)
        assert out["coef"].shape == (2, anchors, 32)
        assert out["proto"].shape == (2, 32, 32, 32)
        assert out["priors"].shape == (anchors, 4)
        assert out["segm"].shape == (2, 4, 16, 16)
        assert out["coef"].abs().max() <= 1.0
        assert out["proto"].min() >= 0.0
        assert "segm" not in model.eval()(images)


def test_priors_layout_scales_and_aspect_ratios() -> None:
    priors = make_priors([(2, 3), (1, 1)], (0.1, 0.5), (1.0, 0.5, 2.0))
    assert priors.shape == ((6 + 1) * 3, 4)
    # first level, row 0, column 1, the three aspect ratios in order
    cell = priors[3:6]
    assert torch.allclose(cell[:, :2], torch.tensor([[0.5, 0.25]] * 3))
    r = 1 / math.sqrt(2)
    assert torch.allclose(cell[:, 2:], torch.tensor([[0.1, 0.1], [0.1 * r, 0.1 / r], [0.1 / r, 0.1 * r]]))
    assert torch.allclose(
        priors[-3:],
        torch.tensor([[0.5, 0.5, 0.5, 0.5], [0.5, 0.5, 0.5 * r, 0.5 / r], [0.5, 0.5, 0.5 / r, 0.5 * r]]),
    )


def test_lite_anchor_scales_follow_yolact_relative_to_the_image() -> None:
    cfg = load_model_config("yolact_res2net_lite")
    model = build_model(cfg, 4)
    priors = model(torch.zeros(1, 3, cfg.input_size, cfg.input_size))["priors"]
    assert priors[0, 2].item() == pytest.approx(24 / 550)  # P3, ratio 1: YOLACT's 24 px at 550
    assert priors[-3, 2].item() == pytest.approx(384 / 550)  # P7


def test_remap_classes_keeps_shared_class_weights() -> None:
    torch.manual_seed(0)
    old = ["ground", "stairs", "person", "door"]
    model = build_model(load_model_config("yolact_res2net_lite"), len(old))
    w_old = model.head.conf.weight.detach().clone().view(3, 5, -1)
    s_old = model.semantic.weight.detach().clone()
    model.remap_classes(old, ["car", "person"])
    w_new = model.head.conf.weight.detach().view(3, 3, -1)
    assert model.num_classes == 2
    assert torch.equal(w_new[:, 0], w_old[:, 0])  # background
    assert torch.equal(w_new[:, 2], w_old[:, 3])  # person: index 2 + 1
    assert not any(torch.equal(w_new[:, 1], w_old[:, j]) for j in range(5))
    assert torch.equal(model.semantic.weight[1], s_old[2])
    with torch.no_grad():
        out = model.train()(torch.zeros(1, 3, 64, 64))
    assert out["conf"].shape[-1] == 3
    assert out["segm"].shape[1] == 2


def test_unknown_config_key_names_the_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nbackbone:\n  kind: res2net\n  widht: 3\n")
    with pytest.raises(InputError, match=r"backbone\.widht") as exc:
        load_model_config(bad)
    assert "\n" not in str(exc.value)
    with pytest.raises(InputError, match="no_such_model"):
        load_model_config("no_such_model")
    wrong_type = tmp_path / "wrong.yaml"
    wrong_type.write_text("name: x\nbackbone:\n  kind: vgg\n")
    with pytest.raises(InputError, match=r"backbone\.kind"):
        load_model_config(wrong_type)


def test_count_parameters_and_macs_by_hand() -> None:
    net = nn.Sequential(nn.Conv2d(3, 8, 3, padding=1), nn.Flatten(), nn.Linear(8 * 4 * 4, 10))
    assert count_parameters(net) == (3 * 9 * 8 + 8) + (128 * 10 + 10)
    assert count_macs(net, 4) == 4 * 4 * 8 * 3 * 9 + 10 * 128


def test_lite_is_much_cheaper_than_the_full_models() -> None:
    lite = load_model_config("yolact_res2net_lite")
    lite_model = build_model(lite, 4)
    assert count_parameters(lite_model) < 3_000_000
    assert count_macs(lite_model, lite.input_size) < 1.5e9
    # YOLACT-ResNet50 has ~30 M parameters (Bolya et al. 2019: 31 M); the lite model must stay a tenth of it
    for full in ("yolact_r50", "yolact_res2net50"):
        n_full = count_parameters(build_model(load_model_config(full), 4))
        assert 28e6 < n_full < 33e6 and count_parameters(lite_model) < n_full / 10, full


def test_group_norm_sits_in_fpn_head_and_protonet_but_never_on_the_prototypes() -> None:
    lite = load_model_config("yolact_res2net_lite")
    assert lite.head_norm == "group"
    model = build_model(lite, 4)
    norms = [name for name, m in model.named_modules() if isinstance(m, nn.GroupNorm)]
    # FPN: 3 smoothing + 2 downsampling convs; head: head_convs; protonet: proto_convs + the conv after upsampling
    assert len(norms) == 5 + lite.head_convs + lite.proto_convs + 1
    assert all(n.startswith(("fpn.smooth", "fpn.down", "head.upfeature", "protonet")) for n in norms)
    last = model.protonet[-1]
    assert isinstance(last[0], nn.Conv2d) and last[0].bias is not None and isinstance(last[1], nn.ReLU)
    # a normalised conv has no bias of its own (GroupNorm's shift replaces it)
    assert model.fpn.smooth[0][0].bias is None
    for full in ("yolact_r50", "yolact_res2net50"):
        assert not any(isinstance(m, nn.GroupNorm) for m in build_model(load_model_config(full), 4).modules())


def test_a_checkpoint_config_without_head_norm_builds_yolacts_norm_free_heads() -> None:
    cfg = load_model_config("yolact_res2net_lite").model_dump()
    del cfg["head_norm"]  # checkpoints written before the key existed
    model = build_model(model_config_from_dict(cfg, "old checkpoint"), 4)
    assert not any(isinstance(m, nn.GroupNorm) for m in model.modules())
    assert isinstance(model.fpn.smooth[0], nn.Conv2d)
