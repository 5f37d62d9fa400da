"""YOLACT loss: hard-negative mining ratio, the area-normalised mask term by hand, the class-weighted dense term by
hand, and descent on one image."""

from __future__ import annotations

import math

import pytest
import torch

from semcli.segmentation.config import load_model_config
from semcli.segmentation.loss import YolactLoss, balanced_class_weights, hard_negatives
from semcli.segmentation.trainer import with_semantic_head
from semcli.segmentation.yolact import build_model


def test_hard_negative_mining_keeps_three_negatives_per_positive() -> None:
    num_priors = 20
    conf = torch.zeros(2, num_priors, 3)
    conf[..., 0] = -torch.arange(num_priors, dtype=torch.float32)  # background loss grows with the index
    conf_t = torch.zeros(2, num_priors, dtype=torch.long)
    conf_t[0, 19] = 1  # one positive: the hardest prior is not a negative candidate
    conf_t[0, 18] = -1  # neutral: never mined
    conf_t[1, [0, 1]] = 2  # two positives -> six negatives
    neg = hard_negatives(conf, conf_t, ratio=3)
    assert neg[0].nonzero().squeeze(1).tolist() == [15, 16, 17]
    assert neg[1].nonzero().squeeze(1).tolist() == [14, 15, 16, 17, 18, 19]


def test_hard_negative_mining_on_an_image_without_objects_keeps_ratio_negatives() -> None:
    conf = torch.randn(1, 10, 2)
    neg = hard_negatives(conf, torch.zeros(1, 10, dtype=torch.long), ratio=3)
    assert int(neg.sum()) == 3


def test_mask_loss_is_cropped_and_normalised_by_box_area() -> None:
    """Prototype logits of 0 give BCE ln 2 per pixel; the box [0.25, 0.75]² on an 8x8 prototype grid covers
    4x4 pixels, the crop (grown by one pixel) 6x6, so the term is 6.125 · ln 2 · 36 / 16."""
    cfg = load_model_config("yolact_res2net_lite")
    box = torch.tensor([[0.25, 0.25, 0.75, 0.75]])
    masks = torch.zeros(1, 64, 64)
    masks[0, 16:48, 16:48] = 1.0
    preds = {
        "loc": torch.zeros(1, 2, 4),
        "conf": torch.zeros(1, 2, 2),
        "coef": torch.ones(1, 2, 1),
        "proto": torch.zeros(1, 8, 8, 1),
        "priors": torch.tensor([[0.5, 0.5, 0.5, 0.5], [0.05, 0.05, 0.1, 0.1]]),
    }
    losses = YolactLoss(cfg)(preds, [{"boxes": box, "labels": torch.tensor([0]), "masks": masks}])
    assert losses["mask"].item() == pytest.approx(6.125 * math.log(2) * 36 / 16, rel=1e-5)
    # one positive (prior 0, exact match: zero box loss), one mined negative, each with CE ln 2
    assert losses["box"].item() == pytest.approx(0.0, abs=1e-6)
    assert losses["class"].item() == pytest.approx(2 * math.log(2), rel=1e-5)
    assert losses["total"].item() == pytest.approx(losses["class"].item() + losses["mask"].item(), rel=1e-6)


def test_loss_decreases_on_one_image() -> None:
    torch.manual_seed(0)
    cfg = load_model_config("yolact_res2net_lite")
    model = build_model(cfg, num_classes=2).train()
    criterion = YolactLoss(cfg)
    size = 96
    image = torch.full((1, 3, size, size), -1.0)
    image[..., 20:60, 30:80] = 1.5
    masks = torch.zeros(1, size, size)
    masks[0, 20:60, 30:80] = 1.0
    target = [
        {
            "boxes": torch.tensor([[30 / size, 20 / size, 80 / size, 60 / size]]),
            "labels": torch.tensor([1]),
            "masks": masks,
        }
    ]
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    history = []
    for _ in range(10):
        losses = criterion(model(image), target)
        assert set(losses) == {"class", "box", "mask", "semantic", "total"}
        opt.zero_grad()
        losses["total"].backward()
        opt.step()
        history.append(losses["total"].item())
    assert history[-1] < 0.6 * history[0]


def test_balanced_class_weights_by_hand() -> None:
    """Shares 1/2, 1/4, 1/8, 1/8: inverse frequency gives every class the same total weight, inverse square root
    w ∝ (√2, 2, √8, √8), both scaled so that a pixel's mean weight is 1; balance 0 leaves plain cross-entropy."""
    shares = [0.5, 0.25, 0.125, 0.125]
    assert balanced_class_weights(shares, 0.0) == pytest.approx([1, 1, 1, 1])
    assert balanced_class_weights(shares, 1.0) == pytest.approx([0.5, 1, 2, 2])
    root = [math.sqrt(2), 2, math.sqrt(8), math.sqrt(8)]
    mean = sum(f * w for f, w in zip(shares, root, strict=True))
    assert balanced_class_weights(shares, 0.5) == pytest.approx([w / mean for w in root])
    absent = balanced_class_weights([0.75, 0.25, 0.0], 1.0)  # a class no training pixel has: large but finite
    assert math.isfinite(absent[2]) and absent[2] > 100 * absent[1]


def test_class_weights_make_the_dense_loss_a_weighted_mean_of_pixel_losses() -> None:
    """Two pixels, background and ground, logits by hand: the loss is (w0·l0 + w1·l1) / (w0 + w1), l = −log softmax."""
    cfg = with_semantic_head(load_model_config("yolact_res2net_lite"), 1)
    logits = torch.tensor([[2.0, 0.0, 0.5, 0.0, 0.0], [1.0, 0.2, 0.0, 0.0, 0.0]]).T.reshape(1, 5, 1, 2)
    target = [{"masks": torch.tensor([[[0.0, 1.0]]]), "labels": torch.tensor([0])}]  # pixel 1 is ground (id 1)
    l0 = -math.log(math.exp(2.0) / (math.exp(2.0) + math.exp(0.5) + 3))
    l1 = -math.log(math.exp(0.2) / (math.exp(1.0) + math.exp(0.2) + 3))
    weights = [0.5, 3.0, 1.0, 1.0, 1.0]
    plain = YolactLoss(cfg, semantic_only=True)({"segm": logits}, target)["semantic"]
    weighted = YolactLoss(cfg, semantic_only=True, class_weights=weights)({"segm": logits}, target)["semantic"]
    assert plain.item() == pytest.approx((l0 + l1) / 2, rel=1e-5)
    assert weighted.item() == pytest.approx((0.5 * l0 + 3.0 * l1) / 3.5, rel=1e-5)
