"""COCO mask and box AP through faster-coco-eval (of the prototype masks and, with a dense head, of the class
image's regions: class_regions.py), per-pixel semantic accuracy / IoU of the class image build-map uses, and
inference timing (model and post-processing apart).

Ground truth and results keep the data set's own image and category ids, so pycocotools scores the written results
files against the original annotation file; only the categories the model knows (matched by name) are scored.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
from faster_coco_eval import COCO, COCOeval_faster
from pycocotools import mask as mask_utils
from rich.console import Console
from rich.table import Table

from semcli.atomic import atomic_path, write_json
from semcli.config import SegmenterConfig
from semcli.segmentation.class_regions import class_regions, pixel_heights
from semcli.segmentation.data import CocoSegmentation
from semcli.segmentation.postprocess import Detections, postprocess
from semcli.segmentation.predictor import class_image, painted_labels
from semcli.segmentation.semantic import confusion, ground_truth_class_image, semantic_metrics
from semcli.segmentation.semantic_head import class_probabilities
from semcli.segmentation.yolact import Yolact


@dataclass
class ApMetrics:
    """COCO AP of one IoU type: mAP@[.5:.95], AP50, AP75, per-class AP / AP50 (None where a class has no ground
    truth), and the class-mean precision at recall 0..1 (101 points) for IoU 0.5 and 0.75."""

    map: float
    ap50: float
    ap75: float
    per_class: dict[str, dict[str, float | None]]
    recall: list[float] = field(default_factory=list)
    precision50: list[float] = field(default_factory=list)
    precision75: list[float] = field(default_factory=list)


def _mean_valid(values: np.ndarray) -> float | None:
    """Mean over entries > -1 (COCOeval marks absent categories with -1); None when there are none."""
    valid = values[values > -1]
    return float(valid.mean()) if valid.size else None


def _class_mean_curve(precision: np.ndarray) -> list[float]:
    """Precision (R,K) averaged over the classes that have ground truth, per recall threshold."""
    present = (precision > -1).any(axis=0)
    if not present.any():
        return [0.0] * precision.shape[0]
    return np.clip(precision[:, present], 0.0, None).mean(axis=1).tolist()


def coco_ap(gt: dict[str, Any], results: list[dict[str, Any]], iou_type: str) -> ApMetrics:
    """Score results (COCO result dicts) against a ground-truth COCO dict with faster-coco-eval."""
    gt_api = COCO(copy.deepcopy(gt))
    names = {c["id"]: c["name"] for c in gt["categories"]}
    empty = {name: {"AP": None, "AP50": None} for name in names.values()}
    if not results or not gt["annotations"]:
        return ApMetrics(0.0, 0.0, 0.0, empty)
    dt_api = gt_api.loadRes(copy.deepcopy(results))
    ev = COCOeval_faster(gt_api, dt_api, iouType=iou_type, print_function=lambda *_: None)
    ev.evaluate()
    ev.accumulate()
    ev.summarize()
    precision = ev.eval["precision"][:, :, :, 0, -1]  # (T iou, R recall, K class) at area all, 100 detections
    per_class = {}
    for k, cat_id in enumerate(ev.params.catIds):
        per_class[names[cat_id]] = {"AP": _mean_valid(precision[:, :, k]), "AP50": _mean_valid(precision[0, :, k])}
    stats = [max(float(s), 0.0) for s in ev.stats[:3]]
    return ApMetrics(
        stats[0],
        stats[1],
        stats[2],
        per_class,
        recall=[float(r) for r in ev.params.recThrs],
        precision50=_class_mean_curve(precision[0]),
        precision75=_class_mean_curve(precision[5]),
    )


def detection_results(
    image_id: int,
    labels: np.ndarray,
    scores: np.ndarray,
    boxes: np.ndarray,
    masks: np.ndarray,
    category_ids: Mapping[int, int],
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """COCO box and mask result dicts of one image's detections (labels are class indices, boxes x1y1x2y2 px),
    under the data set's category ids (class index -> id); classes the data set lacks cannot be scored: left out."""
    box_res, mask_res = [], []
    for i in range(len(labels)):
        cat_id = category_ids.get(int(labels[i]))
        if cat_id is None:
            continue
        x1, y1, x2, y2 = (float(v) for v in boxes[i])
        common = {"image_id": image_id, "category_id": cat_id, "score": float(scores[i])}
        box_res.append({**common, "bbox": [x1, y1, x2 - x1, y2 - y1]})
        rle = mask_utils.encode(np.asfortranarray(masks[i].astype(np.uint8)))
        mask_res.append({**common, "segmentation": {"size": rle["size"], "counts": rle["counts"].decode()}})
    return box_res, mask_res


@dataclass
class Inference:
    """Results of a model over a data set: COCO result dicts (the prototype masks' boxes and masks, and with a dense
    head the class image's regions), per-image timings in milliseconds and the pixel confusion matrix of the class
    image (ids: 0 background, class index + 1)."""

    box_results: list[dict[str, Any]]
    mask_results: list[dict[str, Any]]
    model_ms: list[float]
    post_ms: list[float]
    confusion: np.ndarray | None = None
    region_results: list[dict[str, Any]] = field(default_factory=list)


@torch.no_grad()
def run_inference(
    model: Yolact,
    dataset: CocoSegmentation,
    *,
    score_threshold: float = 0.05,
    top_k: int = 100,
    nms_iou: float = 0.5,
    warmup: int = 0,
    device: str = "cpu",
    class_threshold: float = SegmenterConfig().score_threshold,
    depth_guide: float = SegmenterConfig().depth_guide,
) -> Inference:
    """Predict every image of dataset (one at a time, eval mode); masks at the original image size.

    The first image is run warmup extra times untimed first, so timings exclude one-off start-up costs. The class
    image is made as build-map's model segmenter makes it (predictor.class_image), from detections above
    class_threshold, upsampled guided by the set's depth (``depth_guide``, build-map's default); with a dense
    head its regions are instances too (class_regions, the ground's split at height jumps where the set has depth,
    an up vector and a pinhole, and the other classes' candidates where the head's probability of them is low).
    """
    was_training = model.training
    model.eval()
    num_ids = len(dataset.classes) + 1
    out = Inference([], [], [], [], np.zeros((num_ids, num_ids), dtype=np.int64))
    category_ids = dataset.category_ids()
    painted = painted_labels(model.cfg, dataset.classes)
    for index in range(len(dataset)):
        image, target, meta = dataset[index]
        batch = image[None].to(device)
        depth = target["depth"][None].to(device) if "depth" in target else None
        for _ in range(warmup if index == 0 else 0):
            postprocess(model(batch, depth), [(meta["height"], meta["width"])], score_threshold, top_k, nms_iou)
        t0 = time.perf_counter()
        preds = model(batch, depth)
        t1 = time.perf_counter()
        det = postprocess(preds, [(meta["height"], meta["width"])], score_threshold, top_k, nms_iou)[0]
        t2 = time.perf_counter()
        out.model_ms.append((t1 - t0) * 1e3)
        out.post_ms.append((t2 - t1) * 1e3)
        box_res, mask_res = detection_results(
            meta["image_id"], det.labels, det.scores, det.boxes, det.masks, category_ids
        )
        out.box_results += box_res
        out.mask_results += mask_res
        size = (meta["height"], meta["width"])
        kept = postprocess(preds, [size], class_threshold, top_k, nms_iou, labels=painted)[0]
        truth = ground_truth_class_image(dataset.coco, meta["image_id"], dataset.labels)
        depth_image = dataset.load_depth(index, size) if model.cfg.semantic_head.convs else None  # masks: unused
        predicted = class_image(preds, kept, size, model.cfg, dataset.classes, depth_image, depth_guide)
        out.confusion += confusion(truth, predicted, num_ids)
        if model.cfg.semantic_head.convs:
            regions = _regions(dataset, index, preds["segm"][0], predicted, depth_image)
            out.region_results += detection_results(
                meta["image_id"], regions.labels, regions.scores, regions.boxes, regions.masks, category_ids
            )[1]
    model.train(was_training)
    return out


def _regions(
    dataset: CocoSegmentation, index: int, logits: torch.Tensor, predicted: np.ndarray, depth: np.ndarray | None
) -> Detections:
    """The regions of one image's class image, scored by the head's probabilities (``logits``), the level classes
    split at height jumps where the set has the image's depth and camera pose."""
    pose = dataset.camera_pose(index, predicted.shape)
    heights = None if depth is None or pose is None else pixel_heights(depth, *pose)
    return class_regions(predicted, class_probabilities(logits, predicted.shape), dataset.classes, heights)


def speed_summary(inference: Inference) -> dict[str, float]:
    """Median and 90th percentile of model, post-processing and total milliseconds per image."""
    total = np.add(inference.model_ms, inference.post_ms)
    summary = {}
    for name, values in (("model", inference.model_ms), ("post", inference.post_ms), ("total", total)):
        summary[f"{name}_ms_median"] = float(np.median(values)) if len(values) else float("nan")
        summary[f"{name}_ms_p90"] = float(np.percentile(values, 90)) if len(values) else float("nan")
    return summary


def semantic_summary(inference: Inference, classes: list[str]) -> dict[str, Any]:
    """Pixel accuracy and per-class IoU ("background" and classes) of the inference's class images."""
    num_ids = len(classes) + 1
    matrix = inference.confusion if inference.confusion is not None else np.zeros((num_ids, num_ids), np.int64)
    return semantic_metrics(matrix, classes)


def evaluate(model: Yolact, dataset: CocoSegmentation, **kwargs: Any) -> tuple[dict[str, ApMetrics], Inference]:
    """Mask ("segm") and box ("bbox") AP of a model on a data set, and with a dense head the mask AP of the class
    image's regions ("regions"), with the inference that produced them; per-class AP in the model's class order
    (None for classes without ground truth). The ground truth is checked first."""
    gt = dataset.ground_truth()
    inference = run_inference(model, dataset, **kwargs)
    metrics = {
        "segm": coco_ap(gt, inference.mask_results, "segm"),
        "bbox": coco_ap(gt, inference.box_results, "bbox"),
    }
    if model.cfg.semantic_head.convs:
        metrics["regions"] = coco_ap(gt, inference.region_results, "segm")
    for m in metrics.values():
        m.per_class = {name: m.per_class.get(name, {"AP": None, "AP50": None}) for name in dataset.classes}
    return metrics, inference


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def wide_console() -> Console:
    """A console at least 132 columns wide, so tables stay readable when output goes to a file or pipe."""
    return Console(width=max(132, Console().width))


def metrics_table(metrics: dict[str, ApMetrics], title: str, semantic: dict[str, Any] | None = None) -> Table:
    """A rich table: one row per class plus 'all', mask and box AP / AP50 (and AP75 for all), in percent; with
    ``metrics["regions"]`` also the class regions' mask AP / AP50, with semantic metrics the class image's pixel IoU
    per class (and a background row) and its pixel accuracy."""
    table = Table(title=title)
    segm, bbox, regions = metrics["segm"], metrics["bbox"], metrics.get("regions")
    columns = ["class", "mask AP", "mask AP50", "mask AP75", "box AP", "box AP50", "box AP75"]
    columns += ["region AP", "region AP50"] if regions else []
    for col in columns + (["pixel IoU"] if semantic else []):
        table.add_column(col, justify="left" if col == "class" else "right")
    iou = semantic["iou"] if semantic else {}
    if semantic:
        table.add_row("background", *[""] * (len(columns) - 1), _fmt(iou.get("background")))
    for name in segm.per_class:
        m, b = segm.per_class[name], bbox.per_class[name]
        region = [_fmt(regions.per_class[name]["AP"]), _fmt(regions.per_class[name]["AP50"])] if regions else []
        pixel_iou = [_fmt(iou.get(name))] if semantic else []
        table.add_row(name, _fmt(m["AP"]), _fmt(m["AP50"]), "", _fmt(b["AP"]), _fmt(b["AP50"]), "", *region, *pixel_iou)
    region_all = [_fmt(regions.map), _fmt(regions.ap50)] if regions else []
    accuracy = [f"acc {_fmt(semantic['pixel_accuracy'])}"] if semantic else []
    table.add_row(
        "[bold]all (mAP@[.5:.95])[/]",
        _fmt(segm.map),
        _fmt(segm.ap50),
        _fmt(segm.ap75),
        _fmt(bbox.map),
        _fmt(bbox.ap50),
        _fmt(bbox.ap75),
        *region_all,
        *accuracy,
        end_section=True,
    )
    return table


def plot_pr_curves(metrics: dict[str, ApMetrics], path: Path) -> None:
    """Class-mean precision-recall curves at IoU 0.5 and 0.75 for masks, boxes and class regions, as a PNG
    (atomic)."""
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for kind, label in (("segm", "mask"), ("bbox", "box"), ("regions", "region")):
        m = metrics.get(kind)
        if m is not None and m.recall:
            ax.plot(m.recall, m.precision50, label=f"{label} IoU 0.5 (AP50 {100 * m.ap50:.1f})")
            ax.plot(m.recall, m.precision75, "--", label=f"{label} IoU 0.75 (AP75 {100 * m.ap75:.1f})")
    ax.set(xlabel="recall", ylabel="precision (mean over classes)", xlim=(0, 1), ylim=(0, 1.02), title="PR curves")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def write_report(
    out_dir: Path,
    metrics: dict[str, ApMetrics],
    inference: Inference,
    extra: dict[str, Any],
    semantic: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Write metrics.json (with the semantic metrics when given), results_segm.json / results_bbox.json (COCO
    results; with regions also results_regions.json) and pr_curve.png into out_dir."""
    payload = {**extra, "speed_ms": speed_summary(inference)}
    payload.update({"mask": asdict(metrics["segm"]), "box": asdict(metrics["bbox"])})
    if "regions" in metrics:
        payload["region_mask"] = asdict(metrics["regions"])
        write_json(out_dir / "results_regions.json", inference.region_results)
    if semantic is not None:
        payload["semantic"] = semantic
    write_json(out_dir / "results_segm.json", inference.mask_results)
    write_json(out_dir / "results_bbox.json", inference.box_results)
    write_json(out_dir / "metrics.json", payload)
    plot_pr_curves(metrics, out_dir / "pr_curve.png")
    return payload
