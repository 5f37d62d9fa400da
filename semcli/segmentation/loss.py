"""YOLACT's training loss: softmax class loss with 3:1 online hard-negative mining, smooth-L1 box loss, mask BCE
of sigmoid(prototypes · coefficients) cropped by the GT box and normalised by its area, and the semantic head's
per-class BCE (YOLACT's auxiliary head) or softmax cross-entropy over background + classes (the dense head),
optionally weighted against class imbalance (:func:`balanced_class_weights`)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn
from torch.nn import functional

from semcli.segmentation.box_utils import box_region, match
from semcli.segmentation.config import ModelConfig
from semcli.segmentation.semantic_head import class_targets


def hard_negatives(conf: Tensor, conf_t: Tensor, ratio: int) -> Tensor:
    """[B, A] bool: per image the ``ratio`` x max(1, #positives) background priors (conf_t == 0) with the highest
    background loss; positives and neutral priors are never chosen."""
    bg_loss = torch.logsumexp(conf, dim=-1) - conf[..., 0]
    candidates = conf_t == 0
    bg_loss = bg_loss.detach().masked_fill(~candidates, -1.0)
    rank = bg_loss.argsort(dim=1, descending=True).argsort(dim=1)
    num_neg = (ratio * (conf_t > 0).sum(dim=1, keepdim=True).clamp(min=1)).clamp(max=conf.shape[1] - 1)
    return (rank < num_neg) & candidates


def downsample_masks(masks: Tensor, size: tuple[int, int]) -> Tensor:
    """Binary [N, h, w] masks at ``size`` (area average, then > 0.5)."""
    if masks.shape[0] == 0:
        return masks.new_zeros((0, *size))
    return (functional.interpolate(masks[None].float(), size=size, mode="area")[0] > 0.5).float()


MIN_CLASS_SHARE = 1e-4
"""Pixel share below which a class's weight stops growing (a class absent from the train split gets a finite one)."""


def balanced_class_weights(shares: Sequence[float], balance: float) -> list[float]:
    """Per-class cross-entropy weights w_c ∝ f_c^-balance from pixel shares f_c (background first; a share below
    MIN_CLASS_SHARE counts as that), scaled so that Σ f_c w_c = 1, so each reads against an average pixel's 1 (the
    loss is a weighted mean and does not depend on the scale). Rare classes (doors: ~2% of pixels) count more;
    balance 0 is plain cross-entropy, 0.5 inverse square-root frequency, 1 inverse frequency (every class's total
    weight equal)."""
    f = torch.tensor([max(float(s), MIN_CLASS_SHARE) for s in shares], dtype=torch.float64)
    w = f.pow(-balance)
    return (w / (f * w).sum()).tolist()


class YolactLoss(nn.Module):
    """``forward(preds, targets)`` -> {"class", "box", "mask", "semantic", "total"} (shapes: Yolact.forward;
    targets as CocoSegmentation's). ``semantic_only``: just the semantic term (--trainable semantic or dense);
    ``class_weights``: the dense head's per-class cross-entropy weights (background first), None for equal ones; a
    buffer, so ``.to(device)`` moves them with the module."""

    def __init__(
        self, cfg: ModelConfig, *, semantic_only: bool = False, class_weights: Sequence[float] | None = None
    ) -> None:
        super().__init__()
        self.p = cfg.loss
        self.dense = cfg.semantic_head.convs > 0
        self.semantic_only = semantic_only
        weights = None if class_weights is None else torch.tensor(class_weights, dtype=torch.float32)
        self.register_buffer("class_weights", weights, persistent=False)

    def forward(self, preds: dict[str, Tensor], targets: list[dict[str, Tensor]]) -> dict[str, Tensor]:
        if self.semantic_only:
            semantic = self._dense_loss(preds["segm"], targets) * self.p.semantic_weight
            return {"semantic": semantic, "total": semantic}
        loc, conf, priors = preds["loc"], preds["conf"], preds["priors"].float()
        device = loc.device  # matching in float32 also under mixed precision
        matched = [
            match(t["boxes"].to(device, torch.float32), t["labels"].to(device), priors, self.p.pos_iou, self.p.neg_iou)
            for t in targets
        ]
        conf_t = torch.stack([m[0] for m in matched])
        loc_t = torch.stack([m[1] for m in matched])
        pos = conf_t > 0
        num_pos = pos.sum().clamp(min=1)

        box = functional.smooth_l1_loss(loc[pos], loc_t[pos], reduction="sum") / num_pos
        chosen = pos | hard_negatives(conf, conf_t, self.p.negpos_ratio)
        cls = functional.cross_entropy(conf[chosen], conf_t[chosen], reduction="sum") / num_pos
        proto_size = tuple(preds["proto"].shape[1:3])
        mask = self._mask_loss(preds, targets, pos, [m[2] for m in matched], proto_size)
        losses = {
            "class": cls * self.p.conf_weight,
            "box": box * self.p.box_weight,
            "mask": mask * self.p.mask_weight,
        }
        if "segm" in preds:
            semantic = self._dense_loss if self.dense else self._semantic_loss
            losses["semantic"] = semantic(preds["segm"], targets) * self.p.semantic_weight
        losses["total"] = sum(losses.values(), torch.zeros((), device=device))
        return losses

    def _mask_loss(
        self,
        preds: dict[str, Tensor],
        targets: list[dict[str, Tensor]],
        pos: Tensor,
        gt_index: list[Tensor],
        size: tuple[int, int],
    ) -> Tensor:
        """Mean over trained positives of the in-box BCE sum / box area (both in prototype pixels)."""
        total, count = preds["proto"].new_zeros(()), 0
        for b, target in enumerate(targets):
            idx = pos[b].nonzero().squeeze(1)
            if idx.numel() > self.p.masks_to_train:
                idx = idx[torch.randperm(idx.numel(), device=idx.device)[: self.p.masks_to_train]]
            if idx.numel() == 0:
                continue
            gt = gt_index[b][idx]
            gt_masks = downsample_masks(target["masks"].to(preds["proto"]), size)[gt]
            boxes = target["boxes"].to(preds["proto"])[gt]
            logits = torch.einsum("hwk,nk->nhw", preds["proto"][b], preds["coef"][b, idx])
            bce = functional.binary_cross_entropy_with_logits(logits, gt_masks, reduction="none")
            bce = bce * box_region(boxes, *size)
            area = ((boxes[:, 2] - boxes[:, 0]) * size[1] * (boxes[:, 3] - boxes[:, 1]) * size[0]).clamp(min=1.0)
            total = total + (bce.sum(dim=(1, 2)) / area).sum()
            count += idx.numel()
        return total / max(count, 1)

    def _semantic_loss(self, segm: Tensor, targets: list[dict[str, Tensor]]) -> Tensor:
        """Per-pixel BCE of the semantic head against the union of each class's GT masks, mean over pixels."""
        total = segm.new_zeros(())
        size = tuple(segm.shape[-2:])
        for b, target in enumerate(targets):
            want = segm.new_zeros(segm.shape[1:])
            masks = downsample_masks(target["masks"].to(segm), size)
            labels = target["labels"].to(segm.device)
            want.index_put_((labels,), masks, accumulate=True).clamp_(max=1.0)
            total = total + functional.binary_cross_entropy_with_logits(segm[b], want, reduction="sum") / (
                size[0] * size[1]
            )
        return total / len(targets)

    def _dense_loss(self, segm: Tensor, targets: list[dict[str, Tensor]]) -> Tensor:
        """Per-pixel softmax cross-entropy of the dense head [B, C+1, h, w] against the GT class image: the mean, or
        with class weights the weighted mean (Σ w_y·loss / Σ w_y)."""
        size = (segm.shape[-2], segm.shape[-1])
        want = torch.stack(
            [class_targets(t["masks"].to(segm.device), t["labels"].to(segm.device), size) for t in targets]
        )
        return functional.cross_entropy(segm.float(), want, weight=self.class_weights)
