"""The depth-aware dense head: the depth grid and features against analytic depth images, the data set's depth
input (and its errors), the training corruption's rates, and a head that learns from depth what RGB cannot show."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from seg_shapes import write_tiny_model_config
from source_fixtures import semcli_exit

from semcli.classes import SEGMENTATION_CLASSES
from semcli.errors import InputError
from semcli.segmentation.augment import DEPTH_DROP, DEPTH_HOLES, corrupt_depth
from semcli.segmentation.checkpoint import save_checkpoint
from semcli.segmentation.config import load_model_config, model_config_from_dict
from semcli.segmentation.data import CocoSegmentation
from semcli.segmentation.predictor import Predictor
from semcli.segmentation.preprocess import depth_grid, depth_grid_size, depth_tensor
from semcli.segmentation.semantic_head import SLOPE_SCALE, depth_features
from semcli.segmentation.trainer import TrainConfig, Trainer, with_semantic_head
from semcli.segmentation.yolact import build_model

CLASSES = list(SEGMENTATION_CLASSES)
SIZE = 96


def test_depth_grid_averages_the_known_pixels_of_each_stretched_cell() -> None:
    """A 160x90 image stretched to a 64 px square's 16x16 grid: left half 1 m, right half 3 m; a cell with a hole
    under half its pixels keeps the mean of the rest, one with more than half unknown is unknown."""
    depth = np.ones((90, 160), np.float32)
    depth[:, 80:] = 3.0
    depth[:4, :5] = 0.0  # 20 of cell (0, 0)'s 10 x 5.6 pixels: its mean stays 1 m
    depth[-6:, -10:] = 0.0  # the whole bottom-right cell, and more
    grid = depth_grid(depth, 64)
    assert grid.shape == (16, 16) and grid.dtype == np.float32
    np.testing.assert_allclose(grid[:15, :8], 1.0, rtol=1e-6)
    np.testing.assert_allclose(grid[:15, 8:15], 3.0, rtol=1e-6)
    assert grid[15, 15] == 0.0
    assert np.all(np.isfinite(depth_grid(np.full((90, 160), np.nan, np.float32), 64)))


def test_depth_features_give_the_slopes_of_log_depth() -> None:
    """z = 2·e^(a·row) (a tread seen from above) has ln z slope a per cell along y and none along x; a constant
    depth (a riser facing the camera) has none; next to an unknown cell the slope is 0, as is everything there."""
    a = 0.03
    rows = torch.arange(8, dtype=torch.float64).view(1, 1, 8, 1).expand(1, 1, 8, 6)
    depth = (2.0 * torch.exp(a * rows)).clone()
    depth[0, 0, :, 5] = 2.0
    depth[0, 0, 6, 0] = 0.0
    f = depth_features(depth)
    known, inverse, sx, sy = f[0]
    np.testing.assert_allclose(sy[1:5, 1:4], SLOPE_SCALE * a, rtol=1e-9)
    np.testing.assert_allclose(sx[1:5, 1:4], 0.0, atol=1e-12)
    np.testing.assert_allclose(inverse[3, 2], 1 / (2.0 * np.exp(3 * a)), rtol=1e-9)
    assert float(known[6, 0]) == 0.0 and float(inverse[6, 0]) == 0.0
    assert float(sy[5, 0]) == 0.0 and float(sy[7, 0]) == 0.0 and float(sy[6, 0]) == 0.0
    assert float(sy[3, 5]) == 0.0  # constant depth: no slope


def test_corrupt_depth_withholds_whole_images_and_single_cells_at_their_rates() -> None:
    grid = np.full((40, 40), 2.0, np.float32)
    out = [corrupt_depth(grid, np.random.default_rng([3, i])) for i in range(2000)]
    dropped = np.mean([not o.any() for o in out])
    holes = np.mean([np.mean(o == 0) for o in out if o.any()])
    assert abs(dropped - DEPTH_DROP) < 0.025 and abs(holes - DEPTH_HOLES) < 0.005
    kept = np.concatenate([o[o > 0] for o in out[:50]])
    assert 0.005 < np.std(np.log(kept / 2.0)) < 0.02
    assert np.array_equal(corrupt_depth(grid, np.random.default_rng(7)), corrupt_depth(grid, np.random.default_rng(7)))


def _write_depth_split(root: Path, n: int, seed: int) -> None:
    """Uniform grey images, each split at a random column into ground (a floor's depth, rising along y) and stairs
    (a riser's: constant), on a random side: only the depth tells the classes apart."""
    rng = np.random.default_rng(seed)
    for folder in ("train", "annotations", "depth/train"):
        (root / folder).mkdir(parents=True, exist_ok=True)
    images, anns = [], []
    rows = np.arange(SIZE, dtype=np.float64)[:, None]
    for i in range(n):
        c = int(rng.integers(28, 68))
        ground_left = bool(rng.random() < 0.5)
        Image.fromarray(np.full((SIZE, SIZE, 3), 120, np.uint8)).save(root / "train" / f"{i:03d}.png")
        floor = np.broadcast_to(1.0 * np.exp(0.015 * rows), (SIZE, SIZE))
        depth = np.where((np.arange(SIZE) < c) == ground_left, floor, 2.0)
        Image.fromarray(np.rint(depth * 1000).astype(np.uint16)).save(root / "depth" / "train" / f"{i:03d}.png")
        images.append({"id": i + 1, "file_name": f"{i:03d}.png", "height": SIZE, "width": SIZE})
        left, right = [0, 0, c, 0, c, SIZE, 0, SIZE], [c, 0, SIZE, 0, SIZE, SIZE, c, SIZE]
        for category, poly in ((1, left if ground_left else right), (2, right if ground_left else left)):
            x0, x1 = min(poly[0::2]), max(poly[0::2])
            bbox = [float(x0), 0.0, float(x1 - x0), float(SIZE)]
            ann = {"id": len(anns) + 1, "image_id": i + 1, "category_id": category, "segmentation": [poly]}
            anns.append({**ann, "bbox": bbox, "area": bbox[2] * SIZE, "iscrowd": 0})
    cats = [{"id": k + 1, "name": name} for k, name in enumerate(CLASSES)]
    coco = {"images": images, "annotations": anns, "categories": cats}
    (root / "annotations" / "instances_train.json").write_text(json.dumps(coco))


def test_the_data_set_gives_the_depth_grid_or_zeros_and_names_a_bad_depth_file(tmp_path: Path) -> None:
    _write_depth_split(tmp_path, 2, seed=1)
    data = CocoSegmentation(tmp_path, "train", CLASSES, 64, depth=True)
    _, target, _ = data[0]
    raw = np.array(Image.open(tmp_path / "depth" / "train" / "000.png")).astype(np.float32) / 1000
    np.testing.assert_allclose(target["depth"][0].numpy(), depth_grid(raw, 64), rtol=1e-6)
    assert "depth" not in CocoSegmentation(tmp_path, "train", CLASSES, 64)[0][1]
    with pytest.raises(ValueError, match="augmentation does not move the depth"):
        CocoSegmentation(tmp_path, "train", CLASSES, 64, train=True, depth=True)
    Image.fromarray(np.zeros((10, 10), np.uint16)).save(tmp_path / "depth" / "train" / "001.png")
    with pytest.raises(InputError, match=r"depth/train/001\.png: 10x10 pixels, its image is 96x96"):
        data[1]
    Image.fromarray(np.zeros((96, 96), np.uint8)).save(tmp_path / "depth" / "train" / "001.png")
    with pytest.raises(InputError, match=r"001\.png: depth must be a 16-bit single-channel PNG"):
        data[1]
    (tmp_path / "depth" / "train" / "001.png").unlink()
    with pytest.raises(InputError, match=r"depth/train/001\.png: missing"):
        data[1]
    shutil.rmtree(tmp_path / "depth" / "train")
    _, no_depth, _ = CocoSegmentation(tmp_path, "train", CLASSES, 64, depth=True)[0]
    assert not no_depth["depth"].any()  # a set without depth (COCO): unknown everywhere


def test_a_depth_aware_head_learns_what_only_the_depth_shows(tmp_path: Path) -> None:
    """On grey images whose ground / stairs split only the depth shows, the head trained alone (--trainable semantic
    --depth-inputs on a frozen model) labels the training images from their depth; with the depth withheld it
    cannot do much better than one class per image half."""
    torch.manual_seed(0)
    cfg = load_model_config(write_tiny_model_config(tmp_path / "tiny.yaml"))
    save_checkpoint(
        tmp_path / "frozen.pt",
        {"model": build_model(cfg, 4).state_dict(), "model_config": cfg.model_dump(), "classes": CLASSES},
    )
    _write_depth_split(tmp_path / "data", 8, seed=2)
    config = {"data": tmp_path / "data", "out": tmp_path / "run", "init_from": tmp_path / "frozen.pt"}
    config |= {"semantic_convs": 2, "depth_inputs": True, "trainable": "semantic", "augment": False, "seed": 3}
    config |= {"epochs": 6, "repeat": 20, "batch_size": 4, "optimizer": "adamw", "lr": 5e-3, "weight_decay": 0.0}
    config |= {"warmup_iters": 10, "val_split": None, "check_data": False}
    Trainer(TrainConfig.model_validate(config)).fit()
    predictor = Predictor.from_checkpoint(tmp_path / "run" / "last.pt", score_threshold=1.0)
    assert predictor.cfg.semantic_head.depth_inputs
    data = CocoSegmentation(tmp_path / "data", "train", CLASSES, cfg.input_size)
    with_depth, without = [], []
    for index in range(len(data)):
        rgb, sample = data.load(index)
        truth = np.zeros(rgb.shape[:2], np.uint8)
        for label, mask in zip(sample.labels, sample.masks, strict=True):
            truth[mask > 0] = label + 1
        depth = data.load_depth(index, rgb.shape[:2])
        with_depth.append(np.mean(predictor.class_image(rgb, depth) == truth))
        without.append(np.mean(predictor.class_image(rgb) == truth))
    assert np.mean(with_depth) >= 0.9 and np.mean(without) <= 0.75, (with_depth, without)


def test_a_plain_head_ignores_depth_and_a_depth_aware_one_reads_it() -> None:
    torch.manual_seed(0)
    base = load_model_config("yolact_res2net_lite")
    image = torch.zeros(1, 3, 128, 128)
    near, far = torch.full((1, 1, 32, 32), 1.0), torch.full((1, 1, 32, 32), 4.0)
    with torch.no_grad():
        plain = build_model(with_semantic_head(base, 1), 4).eval()
        assert torch.equal(plain(image, near)["segm"], plain(image, far)["segm"])
        aware = build_model(with_semantic_head(base, 1, True), 4).eval()
        assert not torch.allclose(aware(image, near)["segm"], aware(image, far)["segm"])
        assert torch.equal(aware(image)["segm"], aware(image, torch.zeros_like(near))["segm"])


@pytest.mark.parametrize("size", [320, 321, 330, 550])
def test_the_depth_grid_is_the_heads_output_grid_at_any_input_size(size: int) -> None:
    """P3 is ceil(S/8) cells, the head's output twice that: the depth grid of any input size fits the branch."""
    cfg = with_semantic_head(load_model_config("yolact_res2net_lite"), 1, True).model_copy(update={"input_size": size})
    model = build_model(cfg, 4).eval()
    depth = depth_tensor(np.full((48, 85), 2.0, np.float32), size)
    with torch.no_grad():
        segm = model(torch.zeros(1, 3, size, size), depth)["segm"]
    assert depth.shape[-1] == depth_grid_size(size) == segm.shape[-1] == segm.shape[-2]


def test_depth_inputs_need_a_dense_head_and_no_augmentation_and_depth_in_every_set(tmp_path: Path) -> None:
    base = load_model_config("yolact_res2net_lite").model_dump()
    with pytest.raises(InputError, match=r"semantic_head': .*depth_inputs feed a dense semantic head"):
        model_config_from_dict({**base, "semantic_head": {"convs": 0, "depth_inputs": True}}, "x.yaml")
    with pytest.raises(InputError, match=r"^--semantic-convs / --depth-inputs: .*dense semantic head"):
        with_semantic_head(load_model_config("yolact_res2net_lite"), 0, True)
    _write_depth_split(tmp_path / "data", 2, seed=1)
    tiny = write_tiny_model_config(tmp_path / "tiny.yaml")
    config = {"data": tmp_path / "data", "out": tmp_path / "run", "model_name": str(tiny)}
    config |= {"semantic_convs": 1, "depth_inputs": True, "val_split": None, "check_data": False}
    with pytest.raises(InputError, match="add --no-augment, or --no-depth-inputs"):
        Trainer(TrainConfig.model_validate(config))
    shutil.rmtree(tmp_path / "data" / "depth" / "train")
    with pytest.raises(InputError, match=r"data/train: no depth beside the images"):
        Trainer(TrainConfig.model_validate({**config, "augment": False}))


def test_the_cli_flag_builds_a_depth_aware_head_finetune_can_drop_it_and_eval_warns_without_depth(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`semcli train --depth-inputs --no-augment --dry-run` counts the depth branch; `semcli finetune` from a
    depth-aware checkpoint with augmentation says what to do in one line, and runs with --no-depth-inputs;
    `semcli eval` of it on a set without depth warns and records depth_input false."""
    _write_depth_split(tmp_path / "data", 2, seed=1)
    tiny = str(write_tiny_model_config(tmp_path / "tiny.yaml"))
    common = ["--data", str(tmp_path / "data"), "--semantic-convs", "1", "--dry-run"]
    assert semcli_exit("train", *common, "--model-config", tiny, "--out", str(tmp_path / "plain")) == 0
    plain = capsys.readouterr().out
    argv = ["train", *common, "--model-config", tiny, "--depth-inputs", "--no-augment", "--out", str(tmp_path / "d")]
    assert semcli_exit(*argv) == 0
    aware = capsys.readouterr().out
    count = lambda text: float(text.split("model tiny_test: ")[1].split(" M parameters")[0])  # noqa: E731
    assert count(aware) > count(plain)
    torch.manual_seed(0)
    cfg = with_semantic_head(load_model_config(tiny), 1, True)
    ckpt = tmp_path / "aware.pt"
    save_checkpoint(
        ckpt, {"model": build_model(cfg, 4).state_dict(), "model_config": cfg.model_dump(), "classes": CLASSES}
    )
    finetune = [
        "finetune",
        "--from",
        str(ckpt),
        "--data",
        str(tmp_path / "data"),
        "--dry-run",
        "--out",
        str(tmp_path / "f"),
    ]
    assert semcli_exit(*finetune) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "add --no-augment, or --no-depth-inputs" in err[0], err
    assert semcli_exit(*finetune, "--no-depth-inputs") == 0
    shutil.rmtree(tmp_path / "data" / "depth" / "train")
    out = tmp_path / "eval"
    assert (
        semcli_exit(
            "eval", "--model", str(ckpt), "--data", str(tmp_path / "data"), "--split", "train", "--out", str(out)
        )
        == 0
    )
    assert "no depth beside the train images" in capsys.readouterr().err
    assert json.loads((out / "metrics.json").read_text())["depth_input"] is False
