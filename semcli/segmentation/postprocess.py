"""Network output -> instances: decode boxes, per-class (Fast) NMS, top-k, masks = sigmoid(P·c) cropped by the box,
upsampled to the image size and thresholded at 0.5."""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import Tensor
from torch.nn import functional

from semcli.segmentation.box_utils import decode, fast_nms_mask


@dataclass(frozen=True)
class Detections:
    """Instances of one image: labels (N,) int64 class index 0..C-1, scores (N,) float32, boxes (N, 4) float32
    x1, y1, x2, y2 in pixels, masks (N, H, W) bool at the image size."""

    labels: np.ndarray
    scores: np.ndarray
    boxes: np.ndarray
    masks: np.ndarray

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    @classmethod
    def none(cls, shape: tuple[int, int]) -> Detections:
        """No instance, in an image of ``shape`` (H, W)."""
        empty = np.zeros(0, np.float32)
        return cls(np.zeros(0, np.int64), empty, np.zeros((0, 4), np.float32), np.zeros((0, *shape), bool))


def _class_nms(
    boxes: Tensor, scores: Tensor, score_threshold: float, nms_iou: float, pre_nms_top_k: int
) -> tuple[Tensor, Tensor]:
    """Per-class Fast NMS over candidate boxes [n, 4], scores [n, C] -> (candidate index, class) of the kept ones."""
    k = min(pre_nms_top_k, scores.shape[0])
    top, idx = scores.T.topk(k, dim=1)  # [C, k], sorted by decreasing score
    valid = top > score_threshold
    keep = fast_nms_mask(boxes[idx], nms_iou) & valid
    cls = torch.arange(idx.shape[0], device=idx.device)[:, None].expand_as(idx)
    return idx[keep], cls[keep]


def _instance_masks(proto: Tensor, coef: Tensor, boxes: Tensor, h: int, w: int) -> np.ndarray:
    """(n, h, w) bool: sigmoid(P · c) bilinearly upsampled to the image (OpenCV, half-pixel centres as torch's
    align_corners=False), > 0.5, inside the (normalised) box grown by one pixel (see box_region)."""
    out = np.zeros((coef.shape[0], h, w), dtype=bool)
    if coef.shape[0] == 0:
        return out
    probs = torch.sigmoid(torch.einsum("hwk,nk->nhw", proto, coef)).float().cpu().numpy()
    scale = torch.tensor([w, h, w, h], dtype=boxes.dtype, device=boxes.device)
    grow = torch.tensor([-1, -1, 1, 1], dtype=boxes.dtype, device=boxes.device)
    limits = (boxes * scale + grow).ceil().clamp(min=0)  # pixel c is inside iff x1 - 1 <= c < x2 + 1
    for i, (x1, y1, x2, y2) in enumerate(limits.long().tolist()):
        x2, y2 = min(x2, w), min(y2, h)
        if x2 > x1 and y2 > y1:
            up = cv2.resize(probs[i], (w, h), interpolation=cv2.INTER_LINEAR)
            out[i, y1:y2, x1:x2] = up[y1:y2, x1:x2] > 0.5
    return out


def postprocess(
    preds: dict[str, Tensor],
    sizes: list[tuple[int, int]],
    score_threshold: float = 0.05,
    top_k: int = 100,
    nms_iou: float = 0.5,
    *,
    pre_nms_top_k: int = 200,
    labels: Collection[int] | None = None,
) -> list[Detections]:
    """Detections per image of the batch; ``sizes`` are the (height, width) of the original images, ``top_k`` the
    most detections kept per image, ``pre_nms_top_k`` the candidates per class entering NMS. ``labels``: keep only
    the detections of these classes (of the ``top_k``), so no mask is made for a class the caller does not paint."""
    results = []
    with torch.no_grad():
        probs = functional.softmax(preds["conf"], dim=-1)[..., 1:]
        for b, (h, w) in enumerate(sizes):
            cand = probs[b].amax(dim=1) > score_threshold
            boxes = decode(preds["loc"][b][cand], preds["priors"][cand]).clamp(0, 1)
            cand_probs, cand_coef = probs[b][cand], preds["coef"][b][cand]
            idx, cls = _class_nms(boxes, cand_probs, score_threshold, nms_iou, pre_nms_top_k)
            scores = cand_probs[idx, cls]
            order = scores.argsort(descending=True)[:top_k]
            if labels is not None:
                wanted = torch.as_tensor(list(labels), dtype=cls.dtype, device=cls.device)
                order = order[torch.isin(cls[order], wanted)]
            idx, cls, scores, boxes = idx[order], cls[order], scores[order], boxes[idx[order]]
            masks = _instance_masks(preds["proto"][b], cand_coef[idx], boxes, h, w)
            scale = torch.tensor([w, h, w, h], dtype=boxes.dtype, device=boxes.device)
            results.append(
                Detections(
                    labels=cls.cpu().numpy().astype(np.int64),
                    scores=scores.float().cpu().numpy(),
                    boxes=(boxes * scale).float().cpu().numpy(),
                    masks=masks,
                )
            )
    return results
