"""`semcli eval`: mask and box COCO AP and class-image accuracy / IoU of a checkpoint on a split, plus speed."""

from __future__ import annotations

from pathlib import Path

import typer

from semcli.config import SegmenterConfig
from semcli.errors import InputError
from semcli.notices import warn

MODEL = typer.Option(..., "--model", help="Checkpoint (best.pt / last.pt / segmenter.pt).")
DATA = typer.Option(..., "--data", help="COCO-format data set folder.")
SPLIT = typer.Option(
    None, "--split", help="Split to evaluate (annotations/instances_{split}[2017].json; default test, else val)."
)
OUT = typer.Option(None, "--out", help="Report folder (default: eval_<split> beside the checkpoint).")
SCORE = typer.Option(0.05, "--score-threshold", help="Lowest detection score kept (COCO-style evaluation: low).")
WARMUP = typer.Option(3, "--warmup", min=0, help="Untimed warm-up runs before timing.")
DEVICE = typer.Option("cpu", "--device", help="cpu or cuda[:N].")
THREADS = typer.Option(None, "--threads", help="torch CPU threads (default: torch's).")
GUIDE = typer.Option(
    SegmenterConfig().depth_guide,
    "--depth-guide",
    min=0.0,
    help="Relative depth scale of the class image's depth-guided upsampling, as build-map's segmenter.depth_guide "
    "(0: plain bilinear; sets without depth: bilinear).",
)


def command(
    model: Path = MODEL,
    data: Path = DATA,
    split: str | None = SPLIT,
    out: Path = OUT,
    score_threshold: float = SCORE,
    warmup: int = WARMUP,
    device: str = DEVICE,
    threads: int = THREADS,
    depth_guide: float = GUIDE,
) -> None:
    """Evaluate a segmentation checkpoint: mAP@[.5:.95], AP50, AP75 and per-class AP / AP50 for masks and boxes
    (and for the class image's regions as instances, with a dense head), the class image's per-pixel accuracy and
    IoU (as build-map makes it), ms per image (median, p90; model and post-processing apart); writes
    metrics.json, COCO results, PR curves."""
    import torch  # loaded here, not at import, so the CLI starts fast

    from semcli.segmentation.class_regions import CANDIDATE_PROBABILITY
    from semcli.segmentation.data import CocoSegmentation, default_eval_split
    from semcli.segmentation.evaluation import (
        evaluate,
        metrics_table,
        semantic_summary,
        speed_summary,
        wide_console,
        write_report,
    )
    from semcli.segmentation.layout import depth_folder
    from semcli.segmentation.predictor import Predictor

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise InputError(f"--device {device}: CUDA is not available on this machine")
    if threads:
        torch.set_num_threads(threads)
    console = wide_console()
    split = split or default_eval_split(data)
    predictor = Predictor.from_checkpoint(model, device=device)
    depth, gravity = predictor.cfg.semantic_head.depth_inputs, predictor.cfg.semantic_head.gravity_inputs
    dataset = CocoSegmentation(data, split, predictor.classes, predictor.cfg.input_size, depth=depth, gravity=gravity)
    metrics, inference = evaluate(
        predictor.model, dataset, score_threshold=score_threshold, warmup=warmup, device=device, depth_guide=depth_guide
    )
    if depth and not dataset.has_depth:
        warn(
            "eval-no-depth",
            f"{data}: no depth beside the {split} images ({depth_folder(dataset.files.images)}); the model's "
            "depth-aware head was scored without it (its RGB-only labels)",
        )
    if gravity and not dataset.has_gravity:
        warn(
            "eval-no-gravity",
            f"{dataset.files.annotations}: image records without an up vector and pinhole; the model's "
            "gravity-aware head was scored without them where they are missing",
        )
    semantic = semantic_summary(inference, dataset.classes)
    out = out or model.parent / f"eval_{split}"
    write_report(
        out,
        metrics,
        inference,
        {
            "checkpoint": str(model),
            "data": str(data),
            "split": split,
            "annotations": str(dataset.files.annotations),
            "category_ids": {predictor.classes[k]: v for k, v in sorted(dataset.category_ids().items())},
            "images": len(dataset),
            "depth_input": depth and dataset.has_depth,
            "depth_guide": depth_guide if dataset.has_depth else 0.0,
            "device": device,
        },
        semantic,
    )
    title = f"{model.name} on {data.name}/{split} ({len(dataset)} images, AP / IoU / accuracy in %)"
    console.print(metrics_table(metrics, title, semantic))
    speed = speed_summary(inference)
    console.print(
        f"speed (ms/image after {warmup} warm-up runs, {torch.get_num_threads()} threads): "
        f"model {speed['model_ms_median']:.1f} median / {speed['model_ms_p90']:.1f} p90, "
        f"post-processing {speed['post_ms_median']:.1f} / {speed['post_ms_p90']:.1f}, "
        f"total {speed['total_ms_median']:.1f} / {speed['total_ms_p90']:.1f}"
    )
    if "regions" in metrics:
        console.print(
            "region AP: the class image's regions as instances (class_regions.py; ground split at height jumps, "
            f"joined at one height; the other classes' too where their probability is >= {CANDIDATE_PROBABILITY})"
        )
    regions = ", results_regions.json" if "regions" in metrics else ""
    console.print(f"wrote {out / 'metrics.json'}, results_segm.json, results_bbox.json{regions}, pr_curve.png")
