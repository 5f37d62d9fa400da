"""The dense semantic head (semantic_head.py): its shapes, its targets against the evaluator's ground truth, the class
image it makes with the instance masks, and training it alone on a frozen model (--trainable semantic) or with the
features it reads (--trainable dense)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from PIL import Image
from seg_shapes import write_split, write_tiny_model_config
from typer.testing import CliRunner

from semcli.classes import SEGMENTATION_CLASSES
from semcli.cli import app
from semcli.errors import InputError
from semcli.segmentation import predictor as predictor_module
from semcli.segmentation.check import class_pixel_shares
from semcli.segmentation.checkpoint import blend_weights, load_checkpoint, save_checkpoint
from semcli.segmentation.config import load_model_config
from semcli.segmentation.data import CocoSegmentation, annotation_mask
from semcli.segmentation.postprocess import Detections, postprocess
from semcli.segmentation.predictor import Predictor, class_image, painted_labels
from semcli.segmentation.preprocess import to_tensor
from semcli.segmentation.semantic import ground_truth_class_image
from semcli.segmentation.semantic_head import class_targets, dense_class_image
from semcli.segmentation.trainer import (
    TrainConfig,
    Trainer,
    model_from_checkpoint,
    with_painted_classes,
    with_semantic_head,
)
from semcli.segmentation.yolact import build_model

CLASSES = list(SEGMENTATION_CLASSES)


@pytest.fixture(scope="module", autouse=True)
def _one_thread() -> None:
    """One torch thread, set before the module's trained fixtures (a test run alone got 2 threads beside a job)."""
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tiny_yaml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_model_config(tmp_path_factory.mktemp("cfg") / "tiny.yaml")


def test_dense_head_gives_background_and_class_logits_at_stride_4_in_eval_too() -> None:
    cfg = with_semantic_head(load_model_config("yolact_res2net_lite"), 2)
    model = build_model(cfg, num_classes=4)
    with torch.no_grad():
        for training in (True, False):
            assert model.train(training)(torch.zeros(2, 3, 128, 128))["segm"].shape == (2, 5, 32, 32)


def test_remap_classes_keeps_the_dense_heads_background_and_shared_rows() -> None:
    torch.manual_seed(0)
    model = build_model(with_semantic_head(load_model_config("yolact_res2net_lite"), 1), 4)
    old = model.semantic.classify.weight.detach().clone()
    model.remap_classes(CLASSES, ["car", "person"])
    new = model.semantic.classify.weight.detach()
    assert new.shape[0] == 3
    assert torch.equal(new[0], old[0]) and torch.equal(new[2], old[CLASSES.index("person") + 1])
    assert not any(torch.equal(new[1], old[j]) for j in range(5))


def test_class_targets_match_the_evaluators_ground_truth(tmp_path: Path) -> None:
    """The training target of the dense head is the class image `semcli eval` scores against (overlaps included)."""
    write_split(tmp_path, "train", 3, seed=4, objects=(3, 4))
    data = CocoSegmentation(tmp_path, "train", CLASSES, 96, train=False)
    for index in range(len(data)):
        _, target, meta = data[index]
        truth = ground_truth_class_image(data.coco, meta["image_id"], data.labels)
        ours = class_targets(target["masks"], target["labels"], (96, 96)).numpy()
        assert np.array_equal(ours, truth), index  # the split's images are 96 px: no resampling


def test_class_targets_downsample_by_nearest_pixel_centres() -> None:
    masks = torch.zeros(2, 8, 8)
    masks[0, :, :4] = 1  # class 1 on the left half
    masks[1, 4:, 2:] = 1  # class 3 in the lower right, over it
    ids = class_targets(masks, torch.tensor([1, 3]), (4, 4))
    expected = torch.zeros(4, 4, dtype=torch.long)  # output pixel j samples input pixel 2j + 1
    expected[:, :2] = 2
    expected[2:, 1:] = 4
    assert torch.equal(ids, expected)


def test_class_image_takes_stuff_from_the_dense_head_and_things_from_the_masks() -> None:
    """ground/stairs from the head; person and door masks painted over it; a ground mask does not overrule it."""
    cfg = with_semantic_head(load_model_config("yolact_res2net_lite"), 1)
    logits = torch.full((1, 5, 4, 6), -5.0)
    logits[0, 1, :2] = 5.0  # ground on top
    logits[0, 2, 2:] = 5.0  # stairs below
    masks = np.zeros((2, 4, 6), dtype=bool)
    masks[0, 1:3, 1:3] = True  # person
    masks[1, 2:, 4:] = True  # ground (an instance): not a thing, ignored
    dets = Detections(np.array([2, 0]), np.array([0.9, 0.8], np.float32), np.zeros((2, 4), np.float32), masks)
    out = class_image({"segm": logits}, dets, (4, 6), cfg, CLASSES)
    expected = np.array([[1] * 6, [1, 3, 3, 1, 1, 1], [2, 3, 3, 2, 2, 2], [2] * 6], dtype=np.uint8)
    assert np.array_equal(out, expected)
    plain = class_image({}, dets, (4, 6), load_model_config("yolact_res2net_lite"), CLASSES)
    assert plain[0, 0] == 0 and plain[2, 4] == 1  # no dense head: the masks alone
    head_only = with_painted_classes(cfg, [], CLASSES)
    expected = np.array([[1] * 6, [1] * 6, [2] * 6, [2] * 6], dtype=np.uint8)
    assert np.array_equal(class_image({"segm": logits}, dets, (4, 6), head_only, CLASSES), expected)


def test_paint_classes_go_into_the_runs_model_config_and_must_be_its_classes(tiny_yaml: Path, tmp_path: Path) -> None:
    """--paint-classes sets what the saved checkpoint's class image paints; a name outside the classes is refused."""
    write_split(tmp_path / "data", "train", 2, seed=1)
    base = {"data": tmp_path / "data", "out": tmp_path / "run", "check_data": False, "val_split": None}
    base |= {"model_name": str(tiny_yaml), "semantic_convs": 1, "epochs": 1, "max_iters": 1, "batch_size": 2}
    Trainer(TrainConfig.model_validate({**base, "paint_classes": ["door"]})).fit()
    assert load_checkpoint(tmp_path / "run" / "last.pt")["model_config"]["semantic_head"]["instance_classes"] == [
        "door"
    ]
    with pytest.raises(InputError, match="--paint-classes: 'car' is not one of the run's classes"):
        Trainer(TrainConfig.model_validate({**base, "paint_classes": ["car"], "out": tmp_path / "other"}))


def _checkpoint(tiny_yaml: Path, path: Path, classes: list[str] = CLASSES) -> None:
    torch.manual_seed(1)
    cfg = load_model_config(tiny_yaml)
    model = build_model(cfg, len(classes))
    save_checkpoint(path, {"model": model.state_dict(), "model_config": cfg.model_dump(), "classes": classes})


def _run(data: Path, out: Path, **kw: object) -> Trainer:
    base = {"data": data, "out": out, "batch_size": 4, "seed": 5, "check_data": False, "optimizer": "adamw"}
    base.update(epochs=4, repeat=40, lr=5e-3, weight_decay=0.0, warmup_iters=10, augment=False, grad_clip=None)
    trainer = Trainer(TrainConfig.model_validate({**base, **kw}))
    trainer.fit()
    return trainer


@pytest.fixture(scope="module")
def joint(tmp_path_factory: pytest.TempPathFactory, tiny_yaml: Path) -> Path:
    """A tiny model with a dense head trained on four images (all weights): its run folder."""
    root = tmp_path_factory.mktemp("joint")
    write_split(root / "data", "train", 4, seed=3)
    _run(root / "data", root / "run", model_name=str(tiny_yaml), semantic_convs=2, val_split=None)
    return root


def test_a_dense_head_trained_with_the_model_learns_the_class_images(joint: Path) -> None:
    """Scored by `semcli eval` on the training images: the class image build-map would use is almost all right."""
    run, data = joint / "run", joint / "data"
    result = CliRunner().invoke(app, ["eval", "--model", str(run / "best.pt"), "--data", str(data), "--split", "train"])
    assert result.exit_code == 0, result.output
    semantic = json.loads((run / "eval_train" / "metrics.json").read_text())["semantic"]
    truth = CocoSegmentation(data, "train", CLASSES, 96, train=False)
    background = np.mean([np.mean(ground_truth_class_image(truth.coco, i, truth.labels) == 0) for i in truth.coco.imgs])
    assert background < 0.8 and semantic["pixel_accuracy"] >= 0.9, (background, semantic)


def test_training_the_semantic_head_alone_keeps_the_model_and_picks_by_pixel_accuracy(
    joint: Path, tmp_path: Path
) -> None:
    """--trainable semantic with a new head on the trained model: every other weight (BatchNorm statistics too)
    stays the checkpoint's, best.pt is the epoch of best validation pixel accuracy, and the head learns."""
    data = joint / "data"
    shutil.copytree(data, tmp_path / "data")
    shutil.copy(data / "annotations" / "instances_train.json", tmp_path / "data" / "annotations" / "instances_val.json")
    shutil.copytree(data / "train", tmp_path / "data" / "val")  # validation on the same images: the head must fit
    old = load_checkpoint(joint / "run" / "best.pt")
    trainer = _run(
        tmp_path / "data", tmp_path / "run", init_from=joint / "run" / "best.pt", semantic_convs=3, trainable="semantic"
    )
    state = load_checkpoint(tmp_path / "run" / "last.pt", for_resume=True)
    assert state["model_config"]["semantic_head"]["convs"] == 3
    for name, tensor in old["model"].items():
        if not name.startswith("semantic."):
            torch.testing.assert_close(state["model"][name], tensor, rtol=0, atol=0, msg=name)
    pixel = [h["val"]["pixel_accuracy"] for h in trainer.history]
    assert load_checkpoint(tmp_path / "run" / "best.pt")["epoch"] == int(np.argmax(pixel)) + 1
    assert max(pixel) >= 0.9, pixel


def test_training_the_dense_path_keeps_the_instance_branch_and_never_runs_it(joint: Path, tmp_path: Path) -> None:
    """--trainable dense: the backbone, FPN and semantic head learn by the semantic loss alone while the prediction
    head and protonet keep the checkpoint's weights and are not run; best.pt is the epoch of best pixel accuracy."""
    data = tmp_path / "data"
    shutil.copytree(joint / "data", data)
    shutil.copy(data / "annotations" / "instances_train.json", data / "annotations" / "instances_val.json")
    shutil.copytree(data / "train", data / "val")
    base = {"data": data, "out": tmp_path / "run", "batch_size": 4, "seed": 5, "check_data": False}
    base |= {"optimizer": "adamw", "epochs": 3, "repeat": 10, "lr": 5e-3, "weight_decay": 0.0, "warmup_iters": 5}
    trainer = Trainer(
        TrainConfig.model_validate(
            {**base, "augment": False, "init_from": joint / "run" / "best.pt", "trainable": "dense"}
        )
    )
    calls = []  # the protonet runs once per forward of the instance branch (the prediction head once per level)
    trainer.model.protonet.register_forward_hook(lambda *_: calls.append(1))
    trainer.fit()
    old = load_checkpoint(joint / "run" / "best.pt")["model"]
    new = load_checkpoint(tmp_path / "run" / "last.pt", for_resume=True)["model"]
    params = dict(trainer.model.named_parameters())
    changed = {name for name in params if not torch.equal(new[name], old[name])}
    assert changed == {name for name, param in params.items() if param.requires_grad}  # each one trained has learnt
    assert {name.split(".")[0] for name in changed} == {"backbone", "fpn", "semantic"}
    assert not any(name.startswith("fpn.down.") for name in changed)  # P6/P7: the instance branch's levels
    assert trainer.history[-1]["losses"].keys() == {"semantic", "total"}
    validations = 3  # each epoch's validation runs the whole network (mask AP); training never does
    assert len(calls) == validations * len(trainer.val_set), len(calls)
    pixel = [h["val"]["pixel_accuracy"] for h in trainer.history]
    assert load_checkpoint(tmp_path / "run" / "best.pt")["epoch"] == int(np.argmax(pixel)) + 1


def test_class_pixel_shares_count_each_classs_mask_pixels(joint: Path, tmp_path: Path) -> None:
    """Against the masks rasterised here: each class's share of each image, averaged over the images. One image is
    stored at twice the size (its share counts once, as it trains at the model's size), one annotation states no
    area (its mask counts) and a crowd annotation, which training skips, is added."""
    data = tmp_path / "data"
    shutil.copytree(joint / "data", data)
    path = data / "annotations" / "instances_train.json"
    coco = json.loads(path.read_text())
    big = coco["images"][0]
    big["height"], big["width"] = 2 * big["height"], 2 * big["width"]  # its masks keep their pixels: smaller shares
    coco["annotations"][1].pop("area")
    crowd = {**coco["annotations"][0], "id": 999_999, "iscrowd": 1, "category_id": 4}
    path.write_text(json.dumps({**coco, "annotations": [*coco["annotations"], crowd]}))
    shares = np.zeros((len(coco["images"]), len(CLASSES) + 1))
    row = {info["id"]: i for i, info in enumerate(coco["images"])}
    for ann in coco["annotations"]:
        info = coco["images"][row[ann["image_id"]]]
        mask = annotation_mask(ann["segmentation"], info["height"], info["width"])
        shares[row[ann["image_id"]], ann["category_id"]] += mask.sum() / (info["height"] * info["width"])
    shares[:, 0] = 1 - shares[:, 1:].sum(axis=1)
    got, n = class_pixel_shares(data, "train", CLASSES)
    assert n == len(coco["images"])
    np.testing.assert_allclose(got, shares.mean(axis=0), atol=1e-9)


def test_class_balance_weights_the_head_by_pixel_share_and_picks_by_mean_iou(
    joint: Path, tiny_yaml: Path, tmp_path: Path
) -> None:
    """--class-balance 1: every class present gets the same total weight (share x weight equal), the weights are
    recorded in config.json, and best.pt is the epoch of best validation mean IoU; without a dense head: an error."""
    data = tmp_path / "data"
    shutil.copytree(joint / "data", data)
    shutil.copy(data / "annotations" / "instances_train.json", data / "annotations" / "instances_val.json")
    shutil.copytree(data / "train", data / "val")
    run = tmp_path / "run"
    trainer = _run(data, run, init_from=joint / "run" / "best.pt", trainable="semantic", class_balance=1.0, repeat=10)
    weights = np.array(json.loads((run / "config.json").read_text())["class_weights"])
    shares, _ = class_pixel_shares(data, "train", CLASSES)
    present = shares > 0  # an absent class counts as a 1e-4 share: each class's total is 1/5 of a pixel's mean 1
    assert present.sum() >= 3
    np.testing.assert_allclose(shares[present] * weights[present], 1 / (len(CLASSES) + 1), rtol=1e-3)
    mean_iou = [h["val"]["mean_iou"] for h in trainer.history]
    assert load_checkpoint(run / "best.pt")["epoch"] == int(np.argmax(mean_iou)) + 1
    record = {"val": {"mean_iou": 0.3, "pixel_accuracy": 0.9, "mask_map": 0.0, "mask_ap50": 0.0}}
    other = {"val": {"mean_iou": 0.5, "pixel_accuracy": 0.7, "mask_map": 0.0, "mask_ap50": 0.0}}
    assert trainer._selection_score(other) > trainer._selection_score(record)  # mean IoU, not pixel accuracy, decides
    trainer.config = trainer.config.model_copy(update={"class_balance": 0.0})
    assert trainer._selection_score(other) < trainer._selection_score(record)
    _checkpoint(tiny_yaml, tmp_path / "plain.pt")  # YOLACT's auxiliary semantic conv: nothing to weight
    base = {"data": data, "out": tmp_path / "plain", "check_data": False, "class_balance": 0.5}
    with pytest.raises(InputError, match="--class-balance"):
        Trainer(TrainConfig.model_validate({**base, "init_from": tmp_path / "plain.pt"}))


def test_the_train_command_reports_the_trained_share(joint: Path, tmp_path: Path) -> None:
    run = joint / "run" / "best.pt"
    args = ["train", "--data", str(joint / "data"), "--out", str(tmp_path), "--from", str(run), "--dry-run"]
    result = CliRunner().invoke(app, [*args, "--semantic-convs", "1", "--trainable", "semantic"])
    assert result.exit_code == 0, result.output
    assert " M trained)" in result.output


def test_semantic_channels_give_a_fresh_head_of_that_width_on_the_checkpoints_other_weights(
    tiny_yaml: Path, tmp_path: Path
) -> None:
    """--semantic-channels: the dense head's convs get that many channels (a fresh head), every other weight stays
    the checkpoint's; the checkpoint's own width keeps its head as saved; a width below 8 is refused."""
    torch.manual_seed(2)
    cfg = with_semantic_head(load_model_config(tiny_yaml), 2)
    saved = build_model(cfg, len(CLASSES)).state_dict()
    save_checkpoint(tmp_path / "head.pt", {"model": saved, "model_config": cfg.model_dump(), "classes": CLASSES})
    model, wide = model_from_checkpoint(tmp_path / "head.pt", CLASSES, semantic_channels=24)
    convs = [m for m in model.semantic.body.modules() if isinstance(m, torch.nn.Conv2d)]
    assert wide.semantic_head.channels == 24 and [c.out_channels for c in convs] == [24, 24]
    assert model.semantic.classify.in_channels == 24
    for name, tensor in model.state_dict().items():
        if not name.startswith("semantic."):
            assert torch.equal(tensor, saved[name]), name
    same, kept = model_from_checkpoint(tmp_path / "head.pt", CLASSES, semantic_channels=cfg.semantic_head.channels)
    assert kept == cfg and all(torch.equal(t, saved[k]) for k, t in same.state_dict().items())
    with pytest.raises(InputError, match=r"^--semantic-channels: Input should be greater than or equal to 8"):
        with_semantic_head(cfg, None, channels=4)
    with pytest.raises(InputError, match=r"^--semantic-channels sets the width of a dense semantic head"):
        with_semantic_head(load_model_config(tiny_yaml), None, channels=24)  # its head is YOLACT's auxiliary conv


def test_the_train_command_threads_semantic_channels_to_the_head(joint: Path, tmp_path: Path) -> None:
    """`semcli train --semantic-channels W --dry-run` from a checkpoint counts a head of that width: the printed
    parameter counts of W = 8 and 256 differ by the two heads' difference, counted from the layers built here."""
    run = joint / "run" / "best.pt"
    args = ["train", "--data", str(joint / "data"), "--from", str(run), "--semantic-convs", "2", "--dry-run"]
    printed, built = {}, {}
    cfg = with_semantic_head(model_from_checkpoint(run, CLASSES)[1], 2)
    for width in (8, 256):
        result = CliRunner().invoke(app, [*args, "--semantic-channels", str(width), "--out", str(tmp_path / "r")])
        assert result.exit_code == 0, result.output
        printed[width] = float(result.output.split(" M parameters")[0].split()[-1])
        head = build_model(with_semantic_head(cfg, None, channels=width), len(CLASSES)).semantic
        built[width] = sum(p.numel() for p in head.parameters()) / 1e6
    assert built[256] - built[8] > 0.5  # the difference dwarfs the printed counts' rounding
    assert printed[256] - printed[8] == pytest.approx(built[256] - built[8], abs=0.011)


@pytest.mark.parametrize("mode", ["semantic", "dense"])
def test_trainable_semantic_or_dense_needs_a_trained_model_and_a_dense_head(
    tiny_yaml: Path, tmp_path: Path, mode: str
) -> None:
    write_split(tmp_path / "data", "train", 2, seed=1)
    base = {"data": tmp_path / "data", "out": tmp_path / "run", "check_data": False, "trainable": mode}
    with pytest.raises(InputError, match="--from"):
        Trainer(TrainConfig.model_validate({**base, "model_name": str(tiny_yaml), "semantic_convs": 2}))
    _checkpoint(tiny_yaml, tmp_path / "old.pt")
    with pytest.raises(InputError, match="--semantic-convs"):
        Trainer(TrainConfig.model_validate({**base, "init_from": tmp_path / "old.pt"}))
    _checkpoint(tiny_yaml, tmp_path / "coco.pt", ["car", "person"])  # new classes' rows would stay random, frozen
    with pytest.raises(InputError, match="classes must be"):
        Trainer(TrainConfig.model_validate({**base, "init_from": tmp_path / "coco.pt", "semantic_convs": 2}))
    state = load_checkpoint(tmp_path / "old.pt")
    state["model"] = {k: v for k, v in state["model"].items() if not k.startswith("fpn.")}  # a damaged checkpoint
    save_checkpoint(tmp_path / "damaged.pt", state)
    with pytest.raises(InputError, match=r"damaged\.pt: weights do not match"):
        Trainer(TrainConfig.model_validate({**base, "init_from": tmp_path / "damaged.pt", "semantic_convs": 2}))


def test_dense_class_image_is_the_argmax_of_torchs_bilinear_resize() -> None:
    """OpenCV's channels-last resize (the fast path) against torch's align_corners=False interpolation."""
    torch.manual_seed(3)
    logits = torch.randn(5, 20, 20)
    ours = dense_class_image(logits, (37, 53))
    up = torch.nn.functional.interpolate(logits[None], size=(37, 53), mode="bilinear", align_corners=False)[0]
    assert ours.dtype == np.uint8 and ours.shape == (37, 53)
    assert np.mean(ours == up.argmax(dim=0).numpy()) > 0.999


def test_the_predictor_masks_only_the_painted_classes_and_makes_the_same_class_image(
    joint: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """build-map's Predictor.class_image makes masks only for person/door (postprocess ``labels``) and gives the
    class image made from every detection, on the trained tiny model's images."""
    predictor = Predictor.from_checkpoint(joint / "run" / "best.pt", score_threshold=0.05)
    painted = painted_labels(predictor.cfg, predictor.classes)
    assert painted == [CLASSES.index("person"), CLASSES.index("door")]
    made: list[Detections] = []

    def spy(*args: Any, **kwargs: Any) -> list[Detections]:
        assert kwargs.get("labels") == painted
        made.extend(postprocess(*args, **kwargs))
        return made[-1:]

    monkeypatch.setattr(predictor_module, "postprocess", spy)
    kinds = set()
    for path in sorted((joint / "data" / "train").glob("*.png")):
        rgb = np.asarray(Image.open(path).convert("RGB"))
        with torch.inference_mode():
            preds = predictor.model(to_tensor(rgb, predictor.cfg.input_size))
            every = postprocess(preds, [rgb.shape[:2]], score_threshold=0.05)[0]
            expected = class_image(preds, every, rgb.shape[:2], predictor.cfg, predictor.classes)
        kinds |= {int(label) in painted for label in every.labels}
        np.testing.assert_array_equal(predictor.class_image(rgb), expected)
    assert kinds == {True, False}  # both kinds of detection were there to leave out or paint
    assert made and all(int(label) in painted for d in made for label in d.labels)


def test_a_predictor_that_paints_no_mask_runs_no_instance_branch_and_makes_the_same_class_image(
    joint: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With nothing painted (the shipped model's config) Predictor.class_image asks the network for its dense head
    alone, whose logits are the full forward's, and makes no instance: its class image is the one the full forward
    and every detection make."""
    predictor = Predictor.from_checkpoint(joint / "run" / "best.pt", score_threshold=0.05)
    predictor.cfg = with_painted_classes(predictor.cfg, [], CLASSES)
    assert painted_labels(predictor.cfg, predictor.classes) == []
    asked: list[bool] = []
    forward = predictor.model.forward

    def spy(images: torch.Tensor, depth: torch.Tensor | None = None, instances: bool = True) -> dict:
        asked.append(instances)
        return forward(images, depth, instances)

    monkeypatch.setattr(predictor.model, "forward", spy)
    monkeypatch.setattr(predictor_module, "postprocess", lambda *args, **kwargs: pytest.fail("postprocess ran"))
    for path in sorted((joint / "data" / "train").glob("*.png")):
        rgb = np.asarray(Image.open(path).convert("RGB"))
        with torch.inference_mode():
            full = forward(to_tensor(rgb, predictor.cfg.input_size))
            alone = forward(to_tensor(rgb, predictor.cfg.input_size), instances=False)
            every = postprocess(full, [rgb.shape[:2]], score_threshold=0.05)[0]
            expected = class_image(full, every, rgb.shape[:2], predictor.cfg, predictor.classes)
        assert alone.keys() == {"segm"}
        torch.testing.assert_close(alone["segm"], full["segm"], rtol=0, atol=0)
        asked.clear()
        np.testing.assert_array_equal(predictor.class_image(rgb), expected)
        assert asked == [False]


def test_train_export_blends_the_tuned_weights_with_the_start(joint: Path, tiny_yaml: Path, tmp_path: Path) -> None:
    """`semcli train --from S --export X --blend B`: X holds (1 - B) S + B best.pt, weight by weight (float64
    arithmetic here), with best.pt's config; the blend's ends predict as S and best.pt do; bad uses are one-line
    errors naming what is wrong."""
    data = tmp_path / "data"
    shutil.copytree(joint / "data", data)
    write_split(data, "val", 2, seed=9)
    start, run = joint / "run" / "best.pt", tmp_path / "run"
    args = ["train", "--data", str(data), "--out", str(run), "--from", str(start), "--trainable", "dense"]
    args += [
        "--no-augment",
        "--epochs",
        "1",
        "--max-iters",
        "3",
        "--batch-size",
        "4",
        "--lr",
        "0.005",
        "--warmup-iters",
        "1",
    ]
    result = CliRunner().invoke(app, [*args, "--export", str(tmp_path / "x.pt"), "--blend", "0.25"])
    assert result.exit_code == 0, result.output
    a, b = load_checkpoint(start)["model"], load_checkpoint(run / "best.pt")["model"]
    blend = load_checkpoint(tmp_path / "x.pt")
    assert blend["record"]["blend"] == {"start": str(start), "tuned": str(run / "best.pt"), "alpha": 0.25}
    learnt = [k for k in b if k.startswith("semantic.") and (b[k] - a[k]).abs().max() > 1e-4]
    assert learnt  # trained weights moved far beyond the tolerance below, so the blend is neither end
    for key, tuned in b.items():
        if tuned.is_floating_point():
            expected = 0.75 * a[key].double() + 0.25 * tuned.double()
            torch.testing.assert_close(blend["model"][key].double(), expected, rtol=1e-6, atol=1e-7, msg=key)
        else:
            assert torch.equal(blend["model"][key], tuned), key

    for alpha, end in ((0.0, a), (1.0, b)):  # the ends are the two models' weights, bit for bit (counters: b's)
        result = CliRunner().invoke(
            app, [*args, "--resume", "--export", str(tmp_path / f"{alpha}.pt"), "--blend", str(alpha)]
        )
        assert result.exit_code == 0, result.output
        got = load_checkpoint(tmp_path / f"{alpha}.pt")["model"]
        assert all(torch.equal(got[key], end[key]) for key in end if end[key].is_floating_point()), alpha
    rgb = np.random.default_rng(0).integers(0, 255, (48, 64, 3), np.uint8)
    assert Predictor.from_checkpoint(tmp_path / "x.pt").class_image(rgb).shape == (48, 64)

    no_from = ["train", "--data", str(data), "--out", str(tmp_path / "r2"), "--export", str(tmp_path / "y.pt")]
    result = CliRunner().invoke(app, [*no_from, "--model-config", str(tiny_yaml), "--blend", "0.5"])
    assert isinstance(result.exception, InputError) and "needs --export and --from" in str(result.exception)
    assert not (tmp_path / "r2" / "last.pt").exists()  # refused before any training
    other_head = [*args[:4], str(tmp_path / "r3"), *args[5:], "--semantic-channels", "8"]
    other_head += ["--export", str(tmp_path / "y.pt")]
    result = CliRunner().invoke(app, [*other_head, "--blend", "0.5"])
    assert isinstance(result.exception, InputError), result.output
    assert "--blend" in str(result.exception) and "different model configs" in str(result.exception)
    assert not (tmp_path / "r3" / "last.pt").exists()
    result = CliRunner().invoke(app, [*args, "--resume", "--blend", "0.5"])  # no --export
    assert isinstance(result.exception, InputError) and "needs --export and --from" in str(result.exception)
    state = load_checkpoint(start)
    state["model"] = {k: v[:1] if k.startswith("semantic.") else v for k, v in state["model"].items()}
    save_checkpoint(tmp_path / "other.pt", state)
    with pytest.raises(InputError, match=r"other\.pt, .*best\.pt: weight semantic\.\S+ differs"):
        blend_weights(tmp_path / "other.pt", run / "best.pt", 0.5, tmp_path / "z.pt")
    assert not (tmp_path / "z.pt").exists()
