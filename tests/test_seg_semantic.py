"""Per-pixel semantic accuracy / IoU of the class image in `semcli eval`: analytic counts on a one-image data set with
a fake segmenter whose masks are known, and the shipped checkpoint on sample_data/dataset."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from semcli.classes import SEGMENTATION_CLASSES
from semcli.cli import main
from semcli.config import REPO_ROOT
from semcli.segmentation import evaluation
from semcli.segmentation.config import load_model_config
from semcli.segmentation.data import CocoSegmentation
from semcli.segmentation.postprocess import Detections
from semcli.segmentation.semantic import ground_truth_class_image

H, W = 40, 50


def _rect(x0: int, y0: int, x1: int, y1: int) -> list[list[int]]:
    return [[x0, y0, x1, y0, x1, y1, x0, y1]]


def _ann(ann_id: int, cat: int, x0: int, y0: int, x1: int, y1: int) -> dict:
    bbox = [x0, y0, x1 - x0, y1 - y0]
    segm = _rect(x0, y0, x1, y1)
    return {"id": ann_id, "image_id": 1, "category_id": cat, "segmentation": segm, "bbox": bbox, "area": 1.0}


@pytest.fixture()
def one_image_set(tmp_path: Path) -> CocoSegmentation:
    """One 40x50 image: ground on rows 20-39, a person (cols 10-19, rows 10-29) annotated after it, so it wins the
    overlap, and a 'wall' (a category the model lacks) on rows 0-4, which must stay background."""
    (tmp_path / "test").mkdir()
    (tmp_path / "annotations").mkdir()
    Image.fromarray(np.full((H, W, 3), 120, np.uint8)).save(tmp_path / "test" / "a.png")
    cats = [{"id": i + 1, "name": n} for i, n in enumerate(SEGMENTATION_CLASSES)] + [{"id": 9, "name": "wall"}]
    anns = [_ann(3, 9, 0, 0, W, 5), _ann(7, 3, 10, 10, 20, 30), _ann(5, 1, 0, 20, W, 40)]  # ids out of file order
    coco = {"images": [{"id": 1, "file_name": "a.png", "height": H, "width": W}], "annotations": anns}
    coco["categories"] = cats
    (tmp_path / "annotations" / "instances_test.json").write_text(json.dumps(coco))
    return CocoSegmentation(tmp_path, "test", list(SEGMENTATION_CLASSES), 96)


def test_ground_truth_paints_in_annotation_id_order(one_image_set: CocoSegmentation) -> None:
    truth = ground_truth_class_image(one_image_set.coco, 1, one_image_set.labels)
    expected = np.zeros((H, W), np.uint8)
    expected[20:40, :] = 1  # ground (id 5) first
    expected[10:30, 10:20] = 3  # person (id 7) over it
    np.testing.assert_array_equal(truth, expected)


class _NoNetwork(torch.nn.Module):
    """Stands in for the network, whose outputs the fake post-processing below ignores."""

    def forward(self, images: torch.Tensor, depth: torch.Tensor | None = None) -> torch.Tensor:
        return images


def test_eval_semantic_metrics_are_the_analytic_counts(
    one_image_set: CocoSegmentation, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Fake segmenter: ground on rows 25-39 (score 0.5), the exact person (0.9), a door under the class threshold."""
    masks = np.zeros((3, H, W), bool)
    masks[0, 25:40, :] = True
    masks[1, 10:30, 10:20] = True
    masks[2, :, :] = True
    labels, scores = np.array([0, 2, 3]), np.array([0.5, 0.9, 0.1], np.float32)
    boxes = np.array([[0, 25, W, 40], [10, 10, 20, 30], [0, 0, W, H]], np.float32)

    def fake_postprocess(preds, sizes, score_threshold=0.05, *args, **kwargs) -> list[Detections]:
        keep = scores >= score_threshold
        return [Detections(labels[keep], scores[keep], boxes[keep], masks[keep])]

    monkeypatch.setattr(evaluation, "postprocess", fake_postprocess)
    model = _NoNetwork()
    model.cfg = load_model_config("yolact_res2net_lite")  # no dense semantic head: the class image is the masks'
    _, inference = evaluation.evaluate(model, one_image_set, class_threshold=0.3)
    semantic = evaluation.semantic_summary(inference, one_image_set.classes)
    # truth: person 200 px, ground 1000 - 100 = 900, background 900; predicted ground 750 - 50 = 700, all inside
    # the true ground, whose other 200 px are predicted background; the door (score 0.1) is not painted
    assert semantic["pixel_accuracy"] == pytest.approx((200 + 700 + 900) / (H * W))
    iou = semantic["iou"]
    assert iou["ground"] == pytest.approx(700 / 900)
    assert iou["background"] == pytest.approx(900 / 1100)
    assert iou["person"] == pytest.approx(1.0)
    assert iou["stairs"] is None and iou["door"] is None
    assert inference.confusion.sum() == H * W


def test_shipped_checkpoint_semantic_metrics_in_metrics_json(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "eval"
    argv = ["semcli", "eval", "--model", str(REPO_ROOT / "sample_data" / "segmenter.pt"), "--data"]
    argv += [str(REPO_ROOT / "sample_data" / "dataset"), "--split", "test", "--out", str(out), "--threads", "1"]
    monkeypatch.setattr("sys.argv", argv)
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code in (0, None)
    report = json.loads((out / "metrics.json").read_text())
    semantic = report["semantic"]
    assert set(semantic["iou"]) == {"background", *SEGMENTATION_CLASSES}
    values = [semantic["pixel_accuracy"], *(v for v in semantic["iou"].values() if v is not None)]
    assert all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in values)
    assert semantic["iou"]["background"] is not None and semantic["iou"]["ground"] is not None
    printed = capsys.readouterr().out
    assert "pixel IoU" in printed and "region AP" in printed
    assert report["region_mask"]["per_class"].keys() == set(SEGMENTATION_CLASSES)  # the shipped head's regions
    assert (out / "results_regions.json").is_file()
    assert report["depth_guide"] == 0.05  # build-map's default: the sample set has depth
