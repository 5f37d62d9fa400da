"""Where the shipped segmenter's errors are: the analyses behind sample_data/README.md's last section.

python sample_data/segmenter_errors.py test-split [--model M] [--data runs/wide3500] [--split S] [--every N]
    pixel confusion of the class image on the test split (or split S; every Nth image) (% of all pixels), the
    accuracy of a perfect head at the dense head's output stride and at P3's (twice it), and of averaging the head's
    logits over the image and its mirror image
python sample_data/segmenter_errors.py surfaces [--model M] [--data runs/wide3500] [--split S]
    the class image's errors per true class and surface: horizontal (treads, floor), vertical (risers, a
    staircase's sides, walls, doors) or sloped by the depth's normal against the image's up vector, and nearer or
    farther than 1 m; what each group is labelled and its share of all errors; the images with the most errors
python sample_data/segmenter_errors.py offsets [--model M] [--data runs/wide3500]
    per-class offsets added to the head's logits, fitted on the val split (coordinate search on every 2nd pixel's
    row and column, for pixel accuracy and for mean IoU), and what they do to the test split
python sample_data/segmenter_errors.py regions [--model M] [--data runs/wide3500] [--split S]
    mask AP of the class image's regions as instances (class_regions.py) under each rule: plain connected regions,
    the ground split at height jumps and joined at one height, that with the other classes' candidates (the rules
    `semcli eval` uses), the stairs split and joined too; each from the head's bilinear and its depth-guided labels
    (build-map's default guide); and, for the rules `semcli eval` uses, per class the true instances no instance
    matches (IoU < 0.5), how many of them the head labels under half of, and those ones' median size
python sample_data/segmenter_errors.py candidates [--model M] [--data runs/wide3500] [--split S]
    region mask mAP / AP50 and per-class AP50 of the rule `semcli eval` uses (guided labels, the ground split and
    joined) without candidates, with candidates at probabilities 0.3 / 0.2 / 0.1 / 0.05, with the ground's too, and
    at duplicate IoU 0.6 / 0.8 (candidates at 0.2): the sweep that chose CANDIDATE_PROBABILITY and DUPLICATE_IOU
python sample_data/segmenter_errors.py sample-people [--model M] [--map X]
    the sample session's floor cells labelled person (X: `semcli build-map --model M --out X`), how many lie in
    the walking person's footprint, how far the false person pixels lie behind the nearest person pixel, and
    the person pixel IoU when the depth guide takes each head sample's nearest surface instead of its centre
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import torch
from scipy import ndimage
from torch.nn import functional

from semcli.classes import SEGMENTATION_CLASSES, SemanticClass
from semcli.config import REPO_ROOT, SegmenterConfig
from semcli.errors import InputError
from semcli.geometry import CameraIntrinsics
from semcli.pipeline.register import color_depth
from semcli.segmentation import depth_guided
from semcli.segmentation.class_regions import CANDIDATE_PROBABILITY, LEVEL_CLASSES, class_regions, pixel_heights
from semcli.segmentation.data import CocoSegmentation
from semcli.segmentation.evaluation import coco_ap, detection_results
from semcli.segmentation.layout import PINHOLE_FIELD, UP_FIELD
from semcli.segmentation.predictor import Predictor
from semcli.segmentation.preprocess import depth_tensor, to_tensor
from semcli.segmentation.semantic import ground_truth_class_image
from semcli.segmentation.semantic_head import class_probabilities, dense_class_image
from semcli.session.frames import Source
from semcli.synth.scene import body_mesh, make_scene
from semcli.synth.session import session_rngs

SAMPLE = REPO_ROOT / "sample_data" / "session.mcap"
MODEL = REPO_ROOT / "sample_data" / "segmenter.pt"
NAMES = ("background", "ground", "stairs", "person", "door")


def _confusion(truth: np.ndarray, predicted: np.ndarray, n: int) -> np.ndarray:
    return np.bincount(truth.ravel().astype(np.int64) * n + predicted.ravel(), minlength=n * n).reshape(n, n)


def _iou(m: np.ndarray) -> np.ndarray:
    return np.diag(m) / np.maximum(m.sum(0) + m.sum(1) - np.diag(m), 1)


def _model_and_split(model: Path, data: Path, split: str) -> tuple[Predictor, CocoSegmentation]:
    """The checkpoint's predictor and a split of a data set with depth (and gravity, for a gravity-aware head)."""
    predictor = Predictor.from_checkpoint(model)
    gravity = predictor.cfg.semantic_head.gravity_inputs
    ds = CocoSegmentation(data, split, predictor.classes, predictor.cfg.input_size, depth=True, gravity=gravity)
    if not ds.has_depth:
        raise InputError(f"{data}: no depth beside the {split} images; the analyses need it")
    return predictor, ds


@torch.no_grad()
def test_split(model: Path, data: Path, split: str, every: int) -> None:
    predictor, ds = _model_and_split(model, data, split)
    net, n = predictor.model, len(predictor.classes) + 1
    plain, flipped, oracle, oracle_p3 = (np.zeros((n, n), np.int64) for _ in range(4))
    indices = range(0, len(ds), every)
    for i in indices:
        image, target, meta = ds[i]
        x, d = image[None], target["depth"][None]
        logits = net(x, d, instances=False)["segm"][0]
        mirrored = net(x.flip(-1), d.flip(-1), instances=False)["segm"][0].flip(-1)
        truth = ground_truth_class_image(ds.coco, meta["image_id"], ds.labels)
        size = truth.shape
        plain += _confusion(truth, dense_class_image(logits, size), n)
        flipped += _confusion(truth, dense_class_image((logits.softmax(0) + mirrored.softmax(0)).log(), size), n)
        one_hot = torch.from_numpy(np.eye(n, dtype=np.float32)[truth].transpose(2, 0, 1))[None]
        grid = functional.adaptive_avg_pool2d(one_hot, logits.shape[-2:])  # class shares: a perfect head at its stride
        oracle += _confusion(truth, dense_class_image(grid[0], size), n)
        p3 = functional.adaptive_avg_pool2d(one_hot, [s // 2 for s in logits.shape[-2:]])
        oracle_p3 += _confusion(truth, dense_class_image(p3[0], size), n)
    print(f"{split} split, {len(indices)} images; confusion, % of all pixels (rows: truth; columns: predicted;",
          ", ".join(NAMES[:n]) + ")")  # fmt: skip
    print(np.array2string(100 * plain / plain.sum(), precision=2, suppress_small=True))
    analyses = (
        ("class image", plain),
        ("flip-averaged", flipped),
        ("perfect head at the stride", oracle),
        ("perfect head at P3's stride", oracle_p3),
    )
    for name, m in analyses:
        print(f"{name}: pixel accuracy {100 * np.trace(m) / m.sum():.2f}%, IoU", np.round(100 * _iou(m), 1))


def _verticality(depth: np.ndarray, record: dict) -> np.ndarray:
    """(H, W) |n . up| of each pixel's surface (1 horizontal, 0 vertical; central differences of the back-projected
    depth; 0.5, "sloped", at the border and next to holes)."""
    fx, fy, cx, cy = record[PINHOLE_FIELD]
    h, w = depth.shape
    points = CameraIntrinsics(w, h, fx, fy, cx, cy).back_project(depth)
    du, dv = np.zeros_like(points), np.zeros_like(points)
    du[:, 1:-1], dv[1:-1] = points[:, 2:] - points[:, :-2], points[2:] - points[:-2]
    normal = np.cross(du, dv)
    length = np.linalg.norm(normal, axis=-1)
    cos = np.abs(normal @ np.asarray(record[UP_FIELD])) / np.maximum(length, 1e-12)
    return np.where(length > 0, cos, 0.5)


@torch.no_grad()
def surfaces(model: Path, data: Path, split: str) -> None:
    predictor, ds = _model_and_split(model, data, split)
    if not ds.has_gravity:
        raise InputError(f"{ds.files.annotations}: image records without an up vector and pinhole; surfaces needs them")
    net, n = predictor.model, len(predictor.classes) + 1
    groups: dict[str, np.ndarray] = {}
    wrong_per_image: list[tuple[int, float, str]] = []
    total = 0
    for i in range(len(ds)):
        image, target, meta = ds[i]
        truth = ground_truth_class_image(ds.coco, meta["image_id"], ds.labels)
        labels = dense_class_image(net(image[None], target["depth"][None], instances=False)["segm"][0], truth.shape)
        record = ds.coco.imgs[meta["image_id"]]
        wrong_per_image.append((int((labels != truth).sum()), float((labels == truth).mean()), record["file_name"]))
        depth = ds.load_depth(i, truth.shape)
        assert depth is not None  # _model_and_split checked the depth folder
        total += truth.size
        cos = _verticality(depth, record)
        kinds = {"horizontal": cos > 0.9, "vertical": cos < 0.3, "sloped": (cos >= 0.3) & (cos <= 0.9)}
        kinds |= {"nearer 1 m": (depth > 0) & (depth < 1.0), "1 m or farther": depth >= 1.0}
        for c, name in enumerate(NAMES[:n]):
            for kind, where in kinds.items():
                key = f"{name}, {kind}"
                groups[key] = groups.get(key, np.zeros(n, np.int64)) + np.bincount(
                    labels[(truth == c) & where], minlength=n
                )
    errors = sum(w for w, _, _ in wrong_per_image)
    print(f"{split} split, {len(ds)} images; per true class and surface: % of all pixels, % wrong, labelled as",
          ", ".join(NAMES[:n]) + " (% of the group), % of all errors")  # fmt: skip
    for key, counts in groups.items():
        c, size = NAMES.index(key.split(",")[0]), max(int(counts.sum()), 1)
        wrong = size - int(counts[c])
        print(f"{key:28s} {100 * counts.sum() / total:5.2f}  {100 * wrong / size:5.1f}  "
              f"{np.round(100 * counts / size, 1)}  {100 * wrong / max(errors, 1):5.1f}")  # fmt: skip
    print("images with the most wrong pixels: pixel accuracy, share of all errors")
    for wrong, accuracy, name in sorted(wrong_per_image, reverse=True)[:8]:
        print(f"  {name}  {100 * accuracy:5.1f}%  {100 * wrong / max(errors, 1):4.1f}%")


def _head_outputs(
    predictor: Predictor, ds: CocoSegmentation
) -> Iterator[tuple[dict, torch.Tensor, np.ndarray | None, np.ndarray | None, np.ndarray]]:
    """Per image of the split: its record, the head's logits, its depth, its pixels' heights along up (None without
    depth or pose: pixel_heights) and the head's class probabilities at the image's size."""
    for i in range(len(ds)):
        image, target, meta = ds[i]
        logits = predictor.model(image[None], target["depth"][None], instances=False)["segm"][0]
        size = (meta["height"], meta["width"])
        depth, pose = ds.load_depth(i, size), ds.camera_pose(i, size)
        heights = None if depth is None or pose is None else pixel_heights(depth, *pose)
        yield meta, logits, depth, heights, class_probabilities(logits, size)


@torch.no_grad()
def regions(model: Path, data: Path, split: str) -> None:
    predictor, ds = _model_and_split(model, data, split)
    rules = {  # level classes, candidates' probability
        "connected regions": ((), None),
        "ground split and joined": (LEVEL_CLASSES, None),
        "ground split and joined, candidates": (LEVEL_CLASSES, CANDIDATE_PROBABILITY),
        "stairs split and joined too, candidates": (("ground", "stairs"), CANDIDATE_PROBABILITY),
    }
    guides = {"bilinear": 0.0, "guided": SegmenterConfig().depth_guide}
    results: dict[tuple[str, str], list[dict]] = {(r, g): [] for r in rules for g in guides}
    category_ids = ds.category_ids()
    missed: dict[str, list[tuple[bool, int]]] = {c: [] for c in ds.classes}  # (under half labelled, pixels)
    matched = dict.fromkeys(ds.classes, 0)
    for meta, logits, depth, heights, probabilities in _head_outputs(predictor, ds):
        size = (meta["height"], meta["width"])
        for guide, sigma in guides.items():
            labels = dense_class_image(logits, size, depth, sigma)
            for rule, (level, candidates) in rules.items():
                split_heights = heights if level else None
                found = class_regions(
                    labels, probabilities, ds.classes, split_heights, level, candidate_probability=candidates
                )
                results[rule, guide] += detection_results(
                    meta["image_id"], found.labels, found.scores, found.boxes, found.masks, category_ids
                )[1]
                if (rule, guide) == ("ground split and joined, candidates", "guided"):  # what `semcli eval` scores
                    chosen, chosen_labels = found, labels
        for ann in ds.coco.imgToAnns.get(meta["image_id"], []):
            label = ds.labels.get(ann["category_id"])
            if label is None:
                continue
            truth = ds.coco.annToMask(ann).astype(bool)
            ious = [
                (truth & m).sum() / (truth | m).sum()
                for c, m in zip(chosen.labels, chosen.masks, strict=True)
                if c == label
            ]
            if max(ious, default=0.0) >= 0.5:
                matched[ds.classes[label]] += 1
            else:
                missed[ds.classes[label]].append(((chosen_labels[truth] == label + 1).mean() < 0.5, int(truth.sum())))
    gt = ds.ground_truth()
    print(f"{split} split, {len(ds)} images: region mask mAP / AP50, AP per class ({', '.join(ds.classes)}), %")
    for (rule, guide), found in results.items():
        m = coco_ap(gt, found, "segm")
        per_class = " / ".join(
            f"{100 * m.per_class[c]['AP']:.1f}" for c in ds.classes if m.per_class[c]["AP"] is not None
        )
        print(f"{rule}, {guide} labels: {100 * m.map:.1f} / {100 * m.ap50:.1f}; {per_class}")
    for c in ds.classes:
        small = [n for under, n in missed[c] if under]
        print(f"{c}: {matched[c]} true instances matched, {len(missed[c])} not; {len(small)} of those labelled "
              f"{c} under half, median {np.median(small) if small else 0:.0f} pixels")  # fmt: skip


@torch.no_grad()
def candidates(model: Path, data: Path, split: str) -> None:
    predictor, ds = _model_and_split(model, data, split)
    variants: dict[str, dict] = {"no candidates": {"candidate_probability": None}}
    variants |= {f"candidates >= {t}": {"candidate_probability": t} for t in (0.3, 0.2, 0.1, 0.05)}
    variants["candidates >= 0.1, the ground's too"] = {"candidate_probability": 0.1, "candidate_classes": ds.classes}
    variants |= {
        f"candidates >= 0.2, duplicate IoU {d}": {"candidate_probability": 0.2, "duplicate_iou": d} for d in (0.6, 0.8)
    }
    results: dict[str, list[dict]] = {name: [] for name in variants}
    category_ids = ds.category_ids()
    for meta, logits, depth, heights, probabilities in _head_outputs(predictor, ds):
        labels = dense_class_image(logits, (meta["height"], meta["width"]), depth, SegmenterConfig().depth_guide)
        for name, options in variants.items():
            found = class_regions(labels, probabilities, ds.classes, heights, **options)
            results[name] += detection_results(
                meta["image_id"], found.labels, found.scores, found.boxes, found.masks, category_ids
            )[1]
    gt = ds.ground_truth()
    print(f"{split} split, {len(ds)} images: region mask mAP / AP50, AP50 per class ({', '.join(ds.classes)}), %")
    for name, found in results.items():
        m = coco_ap(gt, found, "segm")
        per_class = " / ".join(
            f"{100 * m.per_class[c]['AP50']:.1f}" for c in ds.classes if m.per_class[c]["AP50"] is not None
        )
        print(f"{name}: {100 * m.map:.1f} / {100 * m.ap50:.1f}; {per_class}")


def _half_size_logits(model: Path, data: Path, split: str) -> tuple[np.ndarray, np.ndarray]:
    """(N, H/2, W/2, C) float32 logits resized to the image and (N, H/2, W/2) true class ids of a split."""
    predictor, ds = _model_and_split(model, data, split)
    logits, truths = [], []
    for i in range(len(ds)):
        image, target, meta = ds[i]
        out = predictor.model(image[None], target["depth"][None], instances=False)["segm"][0]
        truth = ground_truth_class_image(ds.coco, meta["image_id"], ds.labels)
        hwc = np.ascontiguousarray(out.float().permute(1, 2, 0).numpy())
        up = cv2.resize(hwc, truth.shape[::-1], interpolation=cv2.INTER_LINEAR)  # as dense_class_image
        logits.append(up[::2, ::2])
        truths.append(truth[::2, ::2])
    return np.stack(logits), np.stack(truths)


def _scores(logits: np.ndarray, truth: np.ndarray, offsets: np.ndarray) -> tuple[float, np.ndarray]:
    n = logits.shape[-1]
    m = _confusion(truth, (logits + offsets).argmax(-1), n)
    return float(np.trace(m) / m.sum()), _iou(m)


def offsets(model: Path, data: Path) -> None:
    splits = {split: _half_size_logits(model, data, split) for split in ("val", "test")}
    val_logits, val_truth = splits["val"]
    n = val_logits.shape[-1]
    flat_l, flat_t = val_logits.reshape(-1, n), val_truth.ravel()
    for objective in ("pixel accuracy", "mean IoU"):

        def score(b: np.ndarray, objective: str = objective) -> float:
            accuracy, iou = _scores(flat_l, flat_t, b)
            return accuracy if objective == "pixel accuracy" else float(iou.mean())

        best, b = score(np.zeros(n, np.float32)), np.zeros(n, np.float32)
        for step in (0.5, 0.2, 0.1, 0.05):
            improved = True
            while improved:
                improved = False
                for c, d in [(c, d) for c in range(1, n) for d in (-step, step)]:
                    trial = b.copy()
                    trial[c] += d
                    if (s := score(trial)) > best + 1e-7:
                        best, b, improved = s, trial, True
        print(f"for {objective}: offsets {np.round(b, 2)} ({', '.join(NAMES[:n])})")
        for split, (lg, tr) in splits.items():
            (a0, i0), (a1, i1) = (_scores(lg, tr, o) for o in (np.zeros(n, np.float32), b))
            print(f"  {split}: pixel accuracy {100 * a0:.2f} -> {100 * a1:.2f}%, IoU {np.round(100 * i0, 1)} -> "
                  f"{np.round(100 * i1, 1)}")  # fmt: skip


def _nearest_surface_labels(logits: torch.Tensor, depth: np.ndarray, sigma: float) -> np.ndarray:
    """The depth-guided class image with each head sample's depth the nearest known surface of its footprint."""
    hwc = np.ascontiguousarray(logits.float().permute(1, 2, 0).numpy())
    (h, w), (rows, cols) = hwc.shape[:2], depth.shape
    z = np.where(depth > 0, depth, np.inf)
    r = np.round(np.arange(h) * rows / h).astype(int)
    c = np.round(np.arange(w) * cols / w).astype(int)
    nearest = np.minimum.reduceat(np.minimum.reduceat(z, r, axis=0), c, axis=1)
    samples = np.ascontiguousarray(np.where(np.isfinite(nearest), nearest, 0.0), np.float32)
    out = np.empty(depth.shape, np.uint8)
    depth_guided.guided_labels(
        hwc, np.ascontiguousarray(hwc.argmax(axis=2)), np.ascontiguousarray(depth, np.float32), samples, sigma,
        *depth_guided._taps(rows, h), *depth_guided._taps(cols, w), out,
    )  # fmt: skip
    return out


@torch.no_grad()
def sample_people(model: Path, map_dir: Path | None) -> None:
    person, ground = int(SemanticClass.PERSON), int(SemanticClass.GROUND)
    if map_dir is not None:
        layers = np.load(map_dir / "map.npz")
        truth, classes, res = layers["ground_truth_classes"], layers["classes"], float(layers["resolution"])
        ox, oy = (float(v) for v in layers["origin_xy"])
        scene = make_scene(session_rngs(0)[0], "stairs")  # the sample session: `semcli synth --seed 0`
        walked = np.zeros(truth.shape, bool)
        for t in np.arange(60) / 10:  # its 60 frames at 10 fps
            for walker in scene.walkers:
                v = body_mesh(walker, t).vertices
                cols, rows = ((v[:, 0] - ox) / res).astype(int), ((v[:, 1] - oy) / res).astype(int)
                walked[max(rows.min(), 0) : rows.max() + 1, max(cols.min(), 0) : cols.max() + 1] = True
        false = (classes == person) & (truth == ground)
        inside = (false & walked).sum()
        print(f"floor cells labelled person: {false.sum()}, inside the walking person's footprint: {inside}")
    predictor = Predictor.from_checkpoint(model)
    size = predictor.cfg.input_size
    assert tuple(predictor.classes) == SEGMENTATION_CLASSES  # its ids (index + 1) are then the SemanticClass ids
    behind: dict[str, list[np.ndarray]] = {"true": [], "false": []}
    m_centre, m_nearest = np.zeros((6, 6), np.int64), np.zeros((6, 6), np.int64)
    for frame in Source(SAMPLE).frames():
        truth_px = np.minimum(frame.ground_truth.class_image, 5)
        depth = color_depth(frame)
        up = None if frame.pose is None else frame.pose.up
        labels = predictor.class_image(
            frame.color, depth, 0.05, up, frame.color_intrinsics
        )  # as build-map's segmenter, guide 0.05
        m_centre += _confusion(truth_px, labels, 6)
        grid = depth_tensor(depth, size, predictor.cfg.semantic_head.gravity_inputs, up, frame.color_intrinsics)
        logits = predictor.model(to_tensor(frame.color, size), grid, instances=False)["segm"][0]
        m_nearest += _confusion(truth_px, _nearest_surface_labels(logits, depth, 0.05), 6)
        is_person = labels == person
        nearest = ndimage.minimum_filter(np.where(is_person & (depth > 0), depth, np.inf), size=15)
        rel = np.where((depth > 0) & np.isfinite(nearest), depth / nearest - 1.0, np.nan)
        behind["true"].append(rel[is_person & (truth_px == person)])
        behind["false"].append(rel[is_person & (truth_px != person)])
    for kind, values in behind.items():
        v = np.concatenate(values)
        v = v[np.isfinite(v)]
        shares = ", ".join(f"{100 * np.mean(v > t):.1f}% over {t:.0%}" for t in (0.1, 0.2, 0.3, 0.5))
        print(
            f"{kind} person pixels with depth ({v.size}): farther than the nearest person pixel within 7 px: {shares}"
        )
    print(f"person pixel IoU, depth guide with sample centres {100 * _iou(m_centre)[person]:.1f}%, "
          f"with their footprints' nearest surface {100 * _iou(m_nearest)[person]:.1f}%")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="analysis", required=True)
    with_model = argparse.ArgumentParser(add_help=False)
    with_model.add_argument("--model", type=Path, default=MODEL)
    with_data = argparse.ArgumentParser(add_help=False, parents=[with_model])
    with_data.add_argument("--data", type=Path, default=REPO_ROOT / "runs" / "wide3500")
    with_split = argparse.ArgumentParser(add_help=False, parents=[with_data])
    with_split.add_argument("--split", default="test")
    split = sub.add_parser("test-split", parents=[with_split])
    split.add_argument("--every", type=int, default=1, help="score every Nth image of the split")
    sub.add_parser("surfaces", parents=[with_split])
    sub.add_parser("offsets", parents=[with_data])
    sub.add_parser("regions", parents=[with_split])
    sub.add_parser("candidates", parents=[with_split])
    people = sub.add_parser("sample-people", parents=[with_model])
    people.add_argument("--map", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(2)
    try:
        _run(args)
    except InputError as error:
        raise SystemExit(f"error: {error}") from None


def _run(args: argparse.Namespace) -> None:
    if args.analysis == "test-split":
        test_split(args.model, args.data, args.split, args.every)
    elif args.analysis == "surfaces":
        surfaces(args.model, args.data, args.split)
    elif args.analysis == "offsets":
        offsets(args.model, args.data)
    elif args.analysis == "regions":
        regions(args.model, args.data, args.split)
    elif args.analysis == "candidates":
        candidates(args.model, args.data, args.split)
    else:
        sample_people(args.model, args.map)


if __name__ == "__main__":
    main()
