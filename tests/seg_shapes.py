"""Tiny synthetic COCO-format data sets for the segmentation tests: coloured rectangles and ellipses with exact masks,
drawn in numpy (rectangles stored as polygons, ellipses as compressed RLE), one split per call."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image
from pycocotools import mask as mask_utils

from semcli.classes import SEGMENTATION_CLASSES
from semcli.segmentation.checkpoint import save_checkpoint
from semcli.segmentation.config import ModelConfig, load_model_config
from semcli.segmentation.trainer import with_semantic_head
from semcli.segmentation.yolact import Yolact, build_model

COLORS = {"ground": (40, 170, 40), "stairs": (150, 90, 30), "person": (220, 30, 30), "door": (30, 60, 220)}

TINY_MODEL_YAML = """name: tiny_test
input_size: 96
width_multiplier: 0.25
backbone: {kind: res2net, layers: [1, 1, 1, 1], base_width: 26, scale: 4}
fpn_channels: 32
num_prototypes: 8
proto_convs: 1
"""


def write_tiny_model_config(path: Path, kind: str = "res2net") -> Path:
    """A very small YOLACT config (96 px input) so tests train in seconds."""
    path.write_text(TINY_MODEL_YAML.replace("kind: res2net", f"kind: {kind}"))
    return path


def tiny_head_checkpoint(folder: Path, convs: int) -> tuple[Yolact, ModelConfig, Path]:
    """A tiny model with a depth-aware dense head of ``convs`` convs (the four classes), in eval mode, and the
    checkpoint it is saved as (folder/head.pt): the --from of the warm-start tests."""
    cfg = with_semantic_head(load_model_config(str(write_tiny_model_config(folder / "tiny.yaml"))), convs, True)
    model = build_model(cfg, len(SEGMENTATION_CLASSES)).eval()
    path = folder / "head.pt"
    classes = list(SEGMENTATION_CLASSES)
    save_checkpoint(path, {"model": model.state_dict(), "model_config": cfg.model_dump(), "classes": classes})
    return model, cfg, path


def ellipse_mask(h: int, w: int, cx: float, cy: float, rx: float, ry: float) -> np.ndarray:
    """(H,W) uint8 mask of the pixels whose centres lie inside the ellipse."""
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    return (((xx - cx) / rx) ** 2 + ((yy - cy) / ry) ** 2 <= 1.0).astype(np.uint8)


def draw_image(rng: np.random.Generator, size: tuple[int, int], n_objects: int):
    """An image and its instances: list of (class name, mask, kind) with kind 'rect' or 'ellipse'."""
    h, w = size
    img = np.empty((h, w, 3), dtype=np.uint8)
    img[:] = rng.integers(90, 140, size=3)
    objects = []
    for _ in range(n_objects):
        name = SEGMENTATION_CLASSES[int(rng.integers(len(SEGMENTATION_CLASSES)))]
        bw, bh = int(rng.integers(w // 4, w // 2)), int(rng.integers(h // 4, h // 2))
        x0, y0 = int(rng.integers(0, w - bw)), int(rng.integers(0, h - bh))
        if rng.random() < 0.5:
            mask = np.zeros((h, w), dtype=np.uint8)
            mask[y0 : y0 + bh, x0 : x0 + bw] = 1
            kind = "rect"
        else:
            mask = ellipse_mask(h, w, x0 + bw / 2, y0 + bh / 2, bw / 2, bh / 2)
            kind = "ellipse"
        for prev in objects:  # later objects occlude earlier ones
            prev[1][mask > 0] = 0
        img[mask > 0] = COLORS[name]
        objects.append([name, mask, kind, (x0, y0, bw, bh)])
    return img, [o for o in objects if o[1].sum() > 16]


def write_split(root: Path, split: str, n_images: int, seed: int, size=(96, 96), objects=(1, 3), scenes=None):
    """Write root/{split}/*.png and root/annotations/instances_{split}.json; returns the COCO dict."""
    rng = np.random.default_rng(seed)
    (root / split).mkdir(parents=True, exist_ok=True)
    (root / "annotations").mkdir(parents=True, exist_ok=True)
    cats = [{"id": i + 1, "name": n} for i, n in enumerate(SEGMENTATION_CLASSES)]
    images, anns = [], []
    for i in range(n_images):
        img, objs = draw_image(rng, size, int(rng.integers(objects[0], objects[1] + 1)))
        image_id = seed * 1000 + i + 1
        name = f"{image_id:06d}.png"
        Image.fromarray(img).save(root / split / name)
        record = {"id": image_id, "file_name": name, "height": size[0], "width": size[1]}
        if scenes is not None:
            record["scene_id"] = scenes[i]
        images.append(record)
        for name_, mask, kind, (x0, y0, bw, bh) in objs:
            ys, xs = np.nonzero(mask)
            bbox = [float(xs.min()), float(ys.min()), float(xs.max() + 1 - xs.min()), float(ys.max() + 1 - ys.min())]
            if kind == "rect" and mask.sum() == bw * bh:
                x1, y1 = x0 + bw, y0 + bh
                segm: object = [[x0, y0, x1, y0, x1, y1, x0, y1]]
            else:
                rle = mask_utils.encode(np.asfortranarray(mask))
                segm = {"size": rle["size"], "counts": rle["counts"].decode()}
            anns.append(
                {
                    "id": len(anns) + 1 + image_id * 100,
                    "image_id": image_id,
                    "category_id": SEGMENTATION_CLASSES.index(name_) + 1,
                    "segmentation": segm,
                    "bbox": bbox,
                    "area": float(mask.sum()),
                    "iscrowd": 0,
                }
            )
    coco = {"images": images, "annotations": anns, "categories": cats}
    (root / "annotations" / f"instances_{split}.json").write_text(json.dumps(coco))
    return coco
