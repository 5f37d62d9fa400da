"""Predictor: class image from constructed detections, checkpoint round trip, one-line errors for bad checkpoints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from semcli.errors import InputError
from semcli.segmentation.config import load_model_config
from semcli.segmentation.postprocess import Detections, postprocess
from semcli.segmentation.predictor import Predictor, class_image_from_detections
from semcli.segmentation.preprocess import MEAN, STD, to_tensor
from semcli.segmentation.yolact import build_model

CLASSES = ["ground", "stairs", "person", "door"]


def _detections(order: list[int]) -> Detections:
    masks = np.zeros((3, 4, 6), dtype=bool)
    masks[0, :, :4] = True  # label 0 (ground), score 0.5
    masks[1, 1:3, 2:6] = True  # label 2 (person), score 0.9: wins the overlap
    masks[2, 3, :] = True  # label 3 (door), score 0.2: loses everywhere it overlaps
    dets = Detections(
        labels=np.array([0, 2, 3]),
        scores=np.array([0.5, 0.9, 0.2], dtype=np.float32),
        boxes=np.zeros((3, 4), dtype=np.float32),
        masks=masks,
    )
    return Detections(dets.labels[order], dets.scores[order], dets.boxes[order], dets.masks[order])


@pytest.mark.parametrize("order", [[0, 1, 2], [2, 1, 0], [1, 2, 0]])
def test_class_image_higher_score_wins(order: list[int]) -> None:
    expected = np.array(
        [
            [1, 1, 1, 1, 0, 0],
            [1, 1, 3, 3, 3, 3],
            [1, 1, 3, 3, 3, 3],
            [1, 1, 1, 1, 4, 4],
        ],
        dtype=np.uint8,
    )
    out = class_image_from_detections(_detections(order), (4, 6))
    assert out.dtype == np.uint8
    assert np.array_equal(out, expected)


def test_to_tensor_normalises_with_imagenet_statistics() -> None:
    rgb = np.zeros((10, 20, 3), dtype=np.uint8)
    rgb[..., 0] = 255
    x = to_tensor(rgb, 16)
    assert x.shape == (1, 3, 16, 16)
    assert torch.allclose(x[0, 0], torch.full((16, 16), (255 - MEAN[0]) / STD[0]))
    assert torch.allclose(x[0, 2], torch.full((16, 16), -MEAN[2] / STD[2]))


@pytest.fixture
def checkpoint(tmp_path: Path) -> tuple[Path, torch.nn.Module]:
    torch.manual_seed(0)
    cfg = load_model_config("yolact_res2net_lite").model_copy(update={"input_size": 96})
    model = build_model(cfg, len(CLASSES))
    # bias the class logits so that some detections pass the score threshold in an untrained model, and the mask
    # coefficients to +tanh(3) so that their masks (sigmoid of the non-negative prototypes' sum) are not empty
    with torch.no_grad():
        model.head.conf.bias.view(3, 5)[:, 3] += 6.0
        model.head.coef.weight.zero_()
        model.head.coef.bias.fill_(3.0)
    path = tmp_path / "lite.pt"
    torch.save({"model": model.state_dict(), "model_config": cfg.model_dump(), "classes": CLASSES, "epoch": 3}, path)
    return path, model.eval()


def test_checkpoint_round_trip(checkpoint: tuple[Path, torch.nn.Module]) -> None:
    path, model = checkpoint
    predictor = Predictor.from_checkpoint(path, score_threshold=0.3)
    assert predictor.classes == CLASSES
    for key, value in model.state_dict().items():
        assert torch.equal(predictor.model.state_dict()[key], value), key
    rgb = np.random.default_rng(0).integers(0, 255, (60, 80, 3), dtype=np.uint8)
    dets = predictor.predict(rgb)
    with torch.no_grad():
        direct = postprocess(model(to_tensor(rgb, 96)), [(60, 80)], score_threshold=0.3)[0]
    assert len(dets) > 0
    assert np.array_equal(dets.labels, direct.labels)
    assert np.allclose(dets.scores, direct.scores)
    assert np.array_equal(dets.masks, direct.masks)  # the predictor's channels-last weights change nothing
    assert dets.masks.shape == (len(dets), 60, 80)
    assert (dets.boxes[:, [0, 2]] <= 80).all() and (dets.boxes[:, [1, 3]] <= 60).all()
    assert (dets.scores > 0.3).all()
    image = predictor.class_image(rgb)
    assert image.shape == (60, 80) and image.dtype == np.uint8
    assert dets.masks.any() and np.count_nonzero(image == 3) > 0.25 * image.size  # the person masks are drawn
    assert set(np.unique(image)) <= {0, 3}  # only "person" (index 2) was boosted


def test_bad_checkpoints_raise_one_line_input_errors(tmp_path: Path, checkpoint: tuple[Path, torch.nn.Module]) -> None:
    good, model = checkpoint
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00not a checkpoint\n" * 10)
    no_classes = tmp_path / "no_classes.pt"
    torch.save({"model": model.state_dict(), "model_config": torch.load(good)["model_config"]}, no_classes)
    wrong_classes = tmp_path / "wrong_classes.pt"
    ckpt = torch.load(good)
    torch.save({**ckpt, "classes": ["a", "b"]}, wrong_classes)
    bad_config = tmp_path / "bad_config.pt"
    torch.save({**ckpt, "model_config": {**ckpt["model_config"], "depth": 3}}, bad_config)
    cases = {
        tmp_path / "missing.pt": "not found",
        garbage: "not a readable",
        no_classes: "classes",
        wrong_classes: "do not match",
        bad_config: "unknown key 'depth'",
    }
    for path, message in cases.items():
        with pytest.raises(InputError) as exc:
            Predictor.from_checkpoint(path)
        text = str(exc.value)
        assert message in text and str(path) in text and "\n" not in text, text


def test_postprocess_box_and_mask_against_torch_upsampling() -> None:
    """One confident prior with zero offsets: its box is the prior in pixels; its mask equals torch's bilinear
    interpolate of sigmoid(P·c) to the image, > 0.5, restricted to the box grown by one pixel."""
    torch.manual_seed(1)
    hp, wp, k = 20, 24, 4
    priors = torch.tensor([[0.5, 0.4, 0.5, 0.6], [0.2, 0.2, 0.1, 0.1]])
    conf = torch.tensor([[[-5.0, 5.0, -5.0], [5.0, -5.0, -5.0]]])
    preds = {
        "loc": torch.zeros(1, 2, 4),
        "conf": conf,
        "coef": torch.randn(1, 2, k),
        "proto": torch.randn(1, hp, wp, k).relu(),
        "priors": priors,
    }
    h, w = 61, 83
    dets = postprocess(preds, [(h, w)], score_threshold=0.3)[0]
    assert dets.labels.tolist() == [0]
    assert np.allclose(dets.boxes[0], [0.25 * w, 0.1 * h, 0.75 * w, 0.7 * h], atol=1e-4)
    probs = torch.sigmoid(preds["proto"][0] @ preds["coef"][0, 0])
    up = torch.nn.functional.interpolate(probs[None, None], size=(h, w), mode="bilinear", align_corners=False)[0, 0]
    rows, cols = np.mgrid[:h, :w]
    x1, y1, x2, y2 = dets.boxes[0]
    inside = (cols >= x1 - 1) & (cols < x2 + 1) & (rows >= y1 - 1) & (rows < y2 + 1)
    expected = (up.numpy() > 0.5) & inside
    assert expected.sum() > 100
    assert np.array_equal(dets.masks[0], expected)


def _chain_preds() -> dict[str, torch.Tensor]:
    """Boxes A, B, C of class 0 where A-B and B-C overlap by 0.54 and A-C by 0.25, plus D of class 1 on top of A."""
    corners = torch.tensor([[0, 0, 10, 10], [3, 0, 13, 10], [6, 0, 16, 10], [0, 0, 10, 10]], dtype=torch.float32) / 20
    priors = torch.cat(((corners[:, :2] + corners[:, 2:]) / 2, corners[:, 2:] - corners[:, :2]), dim=1)
    conf = torch.full((1, 4, 3), -10.0)
    conf[0, :3, 1] = torch.tensor([3.0, 2.0, 1.0])
    conf[0, 3, 2] = 0.5
    return {
        "loc": torch.zeros(1, 4, 4),
        "conf": conf,
        "coef": torch.ones(1, 4, 1),
        "proto": torch.ones(1, 5, 5, 1),
        "priors": priors,
    }


def test_postprocess_per_class_fast_nms() -> None:
    fast = postprocess(_chain_preds(), [(20, 20)], score_threshold=0.3, nms_iou=0.5)[0]
    # Fast NMS: C is dropped because B (itself dropped) overlaps it; D is another class and survives A.
    assert sorted(zip(fast.labels.tolist(), fast.boxes[:, 0].round().tolist(), strict=True)) == [(0, 0.0), (1, 0.0)]
    assert (np.diff(fast.scores) <= 0).all()
    top1 = postprocess(_chain_preds(), [(20, 20)], score_threshold=0.3, top_k=1)[0]
    assert len(top1) == 1 and top1.labels[0] == 0


def test_postprocess_labels_keeps_that_subset_of_the_detections() -> None:
    """``labels`` leaves out the other classes' detections (no mask made for them), after NMS and top-k: the
    result is the full result's rows of those classes."""
    full = postprocess(_chain_preds(), [(20, 20)], score_threshold=0.3)[0]
    assert sorted(full.labels.tolist()) == [0, 1]
    for wanted in ([1], [0], [], [0, 1]):
        rows = np.isin(full.labels, wanted)
        some = postprocess(_chain_preds(), [(20, 20)], score_threshold=0.3, labels=wanted)[0]
        assert some.labels.tolist() == full.labels[rows].tolist()
        assert np.array_equal(some.scores, full.scores[rows]) and np.array_equal(some.boxes, full.boxes[rows])
        assert some.masks.shape == (len(some), 20, 20) and np.array_equal(some.masks, full.masks[rows])
    top1 = postprocess(_chain_preds(), [(20, 20)], score_threshold=0.3, top_k=1, labels=[1])[0]
    assert len(top1) == 0  # the one detection top-k keeps is of class 0
