"""Per-pixel semantic accuracy and per-class IoU of the class image build-map uses, against COCO ground truth.

Class ids follow the predictor's class image: 0 background, class index + 1 for each model class.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the metrics are numpy alone: build-map's report uses them without loading pycocotools
    from pycocotools.coco import COCO


def ground_truth_class_image(coco: COCO, image_id: int, labels: Mapping[int, int]) -> np.ndarray:
    """(H, W) uint8 class image of one image from its COCO annotations (pycocotools' annToMask): annotations are
    painted in increasing annotation id, so a later one wins where masks overlap; categories the model lacks and
    unannotated pixels are background (0)."""
    info = coco.imgs[image_id]
    out = np.zeros((info["height"], info["width"]), dtype=np.uint8)
    for ann in sorted(coco.imgToAnns.get(image_id, []), key=lambda a: a["id"]):
        label = labels.get(ann["category_id"])
        if label is not None:
            out[coco.annToMask(ann).astype(bool)] = label + 1
    return out


def confusion(truth: np.ndarray, predicted: np.ndarray, num_ids: int) -> np.ndarray:
    """(num_ids, num_ids) int64 pixel counts, rows the true class id and columns the predicted one."""
    index = truth.astype(np.int64).ravel() * num_ids + predicted.astype(np.int64).ravel()
    return np.bincount(index, minlength=num_ids * num_ids).reshape(num_ids, num_ids)


def semantic_metrics(matrix: np.ndarray, classes: Sequence[str]) -> dict[str, object]:
    """Pixel accuracy and IoU per class ("background" first, then classes) of a confusion matrix; IoU is None for
    a class neither true nor predicted anywhere, accuracy None when there are no pixels."""
    total = int(matrix.sum())
    tp = np.diag(matrix).astype(np.float64)
    union = matrix.sum(axis=0) + matrix.sum(axis=1) - tp
    names = ["background", *classes]
    iou = {name: (float(tp[i] / union[i]) if union[i] else None) for i, name in enumerate(names)}
    return {"pixel_accuracy": float(tp.sum() / total) if total else None, "iou": iou}
