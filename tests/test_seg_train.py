"""trainer.py, checkpoint.py and the train / finetune / eval commands on tiny models and data sets: an exact resume,
an overfit to mask AP50 >= 0.9 scored by `semcli eval`, early stopping, finetuning's class remap, COCO pretraining."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from seg_shapes import write_split, write_tiny_model_config
from typer.testing import CliRunner

from semcli.classes import SEGMENTATION_CLASSES
from semcli.cli import app
from semcli.errors import InputError
from semcli.machine import numpy_simd
from semcli.segmentation.checkpoint import load_checkpoint, save_checkpoint
from semcli.segmentation.config import load_model_config
from semcli.segmentation.predictor import Predictor
from semcli.segmentation.trainer import TrainConfig, Trainer
from semcli.segmentation.yolact import build_model

CLASSES = list(SEGMENTATION_CLASSES)


@pytest.fixture(scope="module", autouse=True)
def _one_thread() -> None:
    """One torch thread, set before the module's trained fixtures (a test run alone got 2 threads beside a job)."""
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def shapes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("shapes")
    write_split(root, "train", 6, seed=11)
    write_split(root, "val", 2, seed=12)
    return root


@pytest.fixture(scope="module")
def tiny_yaml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_model_config(tmp_path_factory.mktemp("cfg") / "tiny.yaml")


def _config(data: Path, out: Path, model: Path, **kw) -> TrainConfig:
    base = {"data": data, "out": out, "model_name": str(model), "batch_size": 2, "seed": 5, "check_data": False}
    return TrainConfig.model_validate({**base, **kw})


def test_resume_continues_the_same_loss_curve(shapes: Path, tiny_yaml: Path, tmp_path: Path) -> None:
    """2 epochs in one go == 1 epoch + --resume 1 (warm-up and a step decay straddle the break)."""
    kw = {"schedule": "step", "lr_steps": [1], "warmup_iters": 4, "lr": 5e-3}
    straight = Trainer(_config(shapes, tmp_path / "a", tiny_yaml, epochs=2, **kw))
    straight.fit()
    Trainer(_config(shapes, tmp_path / "b", tiny_yaml, epochs=1, **kw)).fit()
    resumed = Trainer(_config(shapes, tmp_path / "b", tiny_yaml, epochs=2, **kw), resume=True)
    assert resumed.epoch == 1
    resumed.fit()
    assert len(straight.iter_losses) == 6
    np.testing.assert_array_equal(resumed.iter_losses, straight.iter_losses)
    for (name, a), b in zip(straight.model.state_dict().items(), resumed.model.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)
    other = Trainer(_config(shapes, tmp_path / "c", tiny_yaml, epochs=1, **{**kw, "seed": 6}))
    other.fit()
    assert other.iter_losses != straight.iter_losses[:3]
    with (tmp_path / "b" / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["epoch"] for r in rows] == ["1", "2"] and "mask_ap50" in rows[0]
    assert load_checkpoint(tmp_path / "b" / "last.pt", for_resume=True)["epoch"] == 2


def test_stop_after_splits_a_cosine_run_without_changing_it(shapes: Path, tiny_yaml: Path, tmp_path: Path) -> None:
    """`train --epochs 3 --stop-after 1`, then (moved to another folder) `--resume --stop-after 2`, then `--resume`:
    the same weights and learning rates as 3 epochs in one go (the cosine spans the 3 epochs in both)."""
    base = ["train", "--data", str(shapes), "--model-config", str(tiny_yaml), "--batch-size", "2", "--seed", "5"]
    base += ["--lr", "5e-3", "--warmup-iters", "2", "--threads", "1"]
    runner = CliRunner()
    assert runner.invoke(app, [*base, "--epochs", "3", "--out", str(tmp_path / "a")]).exit_code == 0
    split = tmp_path / "b"
    first = runner.invoke(app, [*base, "--epochs", "3", "--stop-after", "1", "--out", str(split)])
    assert first.exit_code == 0, first.output
    assert load_checkpoint(split / "last.pt", for_resume=True)["epoch"] == 1
    split = split.rename(tmp_path / "moved")  # a stopped run goes on in the folder it is in now
    resume = ["train", "--data", str(shapes), "--out", str(split), "--resume", "--threads", "1"]
    assert runner.invoke(app, [*resume, "--stop-after", "2"]).exit_code == 0
    assert load_checkpoint(split / "last.pt", for_resume=True)["epoch"] == 2
    assert not (tmp_path / "b").exists()
    assert runner.invoke(app, resume).exit_code == 0
    rows = {}
    for run in ("a", "moved"):
        with (tmp_path / run / "results.csv").open() as fh:
            rows[run] = [(r["epoch"], r["lr"], r["loss_total"]) for r in csv.DictReader(fh)]
    assert len(rows["a"]) == 3 and rows["a"] == rows["moved"]
    a = load_checkpoint(tmp_path / "a" / "last.pt", for_resume=True)["model"]
    b = load_checkpoint(split / "last.pt", for_resume=True)["model"]
    for name, tensor in a.items():
        torch.testing.assert_close(tensor, b[name], rtol=0, atol=0, msg=name)


def test_overfit_reaches_mask_ap50(tmp_path: Path, tiny_yaml: Path) -> None:
    """A handful of images, no augmentation: the model must learn them; scored by `semcli eval` on the same split."""
    data = tmp_path / "data"
    write_split(data, "train", 4, seed=3)
    config = _config(
        data, tmp_path / "run", tiny_yaml, epochs=5, repeat=50, batch_size=4, optimizer="adamw", lr=3e-3,
        weight_decay=0.0, warmup_iters=10, augment=False, val_split=None, grad_clip=None,
    )  # fmt: skip
    Trainer(config).fit()
    run = tmp_path / "run"
    for name in ("last.pt", "best.pt", "results.csv", "loss.png", "map.png", "config.json", "environment.json"):
        assert (run / name).is_file(), name
    env = json.loads((run / "environment.json").read_text())  # what decides whether another machine's run is bitwise
    assert env["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability() and env["numpy_simd"] == numpy_simd()
    result = CliRunner().invoke(app, ["eval", "--model", str(run / "best.pt"), "--data", str(data), "--split", "train"])
    assert result.exit_code == 0, result.output
    metrics = json.loads((run / "eval_train" / "metrics.json").read_text())
    assert metrics["mask"]["ap50"] >= 0.9, metrics["mask"]
    assert metrics["speed_ms"]["model_ms_median"] > 0 and "mask AP50" in result.output


def test_early_stopping(shapes: Path, tiny_yaml: Path, tmp_path: Path) -> None:
    """No learning (lr ~ 0): the validation score never improves after epoch 1, so patience 2 stops at epoch 3."""
    trainer = Trainer(_config(shapes, tmp_path, tiny_yaml, epochs=8, max_iters=1, lr=1e-12, patience=2))
    history = trainer.fit()
    assert [h["epoch"] for h in history] == [1, 2, 3]
    assert load_checkpoint(tmp_path / "best.pt")["epoch"] == 1


def test_finetune_keeps_the_shared_class(shapes: Path, tiny_yaml: Path, tmp_path: Path) -> None:
    """finetune from a ('car', 'person', 'dog') checkpoint onto our classes: person keeps its class-score rows."""
    cfg = load_model_config(tiny_yaml)
    old_classes = ["car", "person", "dog"]
    torch.manual_seed(0)
    old = build_model(cfg, len(old_classes))
    save_checkpoint(
        tmp_path / "old.pt", {"model": old.state_dict(), "model_config": cfg.model_dump(), "classes": old_classes}
    )
    out = tmp_path / "ft"
    args = ["finetune", "--from", str(tmp_path / "old.pt"), "--data", str(shapes), "--out", str(out)]
    result = CliRunner().invoke(app, [*args, "--epochs", "1", "--max-iters", "1", "--lr", "1e-12", "--batch-size", "2"])
    assert result.exit_code == 0, result.output
    state = load_checkpoint(out / "best.pt")
    assert state["classes"] == CLASSES
    anchors = len(cfg.aspect_ratios)
    w_old = old.head.conf.weight.detach().view(anchors, len(old_classes) + 1, -1)
    w_new = state["model"]["head.conf.weight"].view(anchors, len(CLASSES) + 1, -1)
    person_old, person_new = old_classes.index("person") + 1, CLASSES.index("person") + 1
    torch.testing.assert_close(w_new[:, person_new], w_old[:, person_old], atol=1e-6, rtol=0)
    torch.testing.assert_close(w_new[:, 0], w_old[:, 0], atol=1e-6, rtol=0)  # background
    assert not torch.allclose(w_new[:, CLASSES.index("door") + 1], w_old[:, 1])
    Predictor.from_checkpoint(out / "best.pt")  # the inference side reads what training wrote


def test_coco_pretraining_path(coco_tiny: Path, tiny_yaml: Path, tmp_path: Path) -> None:
    """`semcli train` on real COCO 2017 (80 categories from the data set), then finetune onto our 4 classes."""
    out = tmp_path / "coco"
    args = ["train", "--data", str(coco_tiny), "--model-config", str(tiny_yaml), "--out", str(out), "--epochs", "1"]
    result = CliRunner().invoke(app, [*args, "--max-iters", "2", "--batch-size", "2", "--threads", "1"])
    assert result.exit_code == 0, result.output
    raw = json.loads((coco_tiny / "annotations" / "instances_train2017.json").read_text())
    names = [c["name"] for c in sorted(raw["categories"], key=lambda c: c["id"])]
    state = load_checkpoint(out / "last.pt", for_resume=True)
    assert state["classes"] == names and len(names) == 80
    assert "mask_map" in state["history"][0]["val"]
    manifest = json.loads((out / "split_manifest.json").read_text())
    assert {len(v) for v in manifest["splits"].values()} == {80}
    model = build_model(load_model_config(tiny_yaml), 80)
    model.load_state_dict(state["model"])
    trainer = Trainer(TrainConfig(data=coco_tiny, out=tmp_path / "ft", init_from=out / "last.pt", classes=CLASSES))
    anchors = len(model.cfg.aspect_ratios)
    w_coco = model.head.conf.weight.detach().view(anchors, 81, -1)[:, names.index("person") + 1]
    w_ours = trainer.model.head.conf.weight.detach().view(anchors, 5, -1)[:, CLASSES.index("person") + 1]
    torch.testing.assert_close(w_ours, w_coco, rtol=0, atol=0)


def test_dry_run_and_bad_input(shapes: Path, tiny_yaml: Path, tmp_path: Path) -> None:
    args = [
        "train",
        "--data",
        str(shapes),
        "--model-config",
        str(tiny_yaml),
        "--out",
        str(tmp_path / "dry"),
        "--dry-run",
    ]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    params = sum(p.numel() for p in build_model(load_model_config(tiny_yaml), 4).parameters())
    assert f"{params / 1e6:.2f} M parameters" in result.output and "GFLOPs" in result.output
    assert "train: 6 images" in result.output and "val: 2 images" in result.output  # the data-set check ran
    assert not (tmp_path / "dry" / "last.pt").exists()
    with pytest.raises(InputError, match=r"last\.pt"):
        Trainer(_config(shapes, tmp_path / "none", tiny_yaml), resume=True)
    result = CliRunner().invoke(app, ["train", "--data", str(tmp_path / "missing")])
    assert isinstance(result.exception, InputError) and "missing" in str(result.exception)


def test_add_data_joins_another_train_split(
    shapes: Path, tiny_yaml: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`--add-data B`: B's train split follows --data's in the epoch's index space (B's first image is index 6),
    validation stays --data's, the manifest lists B, and a resumed run keeps B without being told again."""
    other = tmp_path / "other"
    write_split(other, "train", 3, seed=21)
    config = _config(shapes, tmp_path / "run", tiny_yaml, epochs=1, check_data=True, extra_data=[other])
    trainer = Trainer(config)
    assert len(trainer.train_set) == 9 and trainer.iters_per_epoch == 5
    assert len(trainer.val_set) == 2
    image, _, meta = trainer.train_set[6]
    assert meta["image_id"] == 21001 and image.shape[-1] == 96
    trainer.fit()
    assert "other/train: 3 images" in capsys.readouterr().out
    manifest = json.loads((tmp_path / "run" / "split_manifest.json").read_text())
    assert manifest["data"] == str(shapes) and [m["data"] for m in manifest["extra"]] == [str(other)]
    names = [e["file_name"] for e in manifest["extra"][0]["splits"]["train"]]
    assert names == ["021001.png", "021002.png", "021003.png"]
    resumed = Trainer(_config(shapes, tmp_path / "run", tiny_yaml), resume=True)
    assert resumed.config.extra_data == [other] and len(resumed.train_set) == 9


def test_add_data_refuses_an_evaluation_image(shapes: Path, tiny_yaml: Path, tmp_path: Path) -> None:
    """A training image of the added set byte-identical to one of --data's val images is split leakage (named),
    as is a missing --add-data folder on the command line."""
    other = tmp_path / "other"
    write_split(other, "train", 2, seed=22)
    val_image = sorted((shapes / "val").iterdir())[0]
    (other / "train" / "022002.png").write_bytes(val_image.read_bytes())
    trainer = Trainer(_config(shapes, tmp_path / "run", tiny_yaml, extra_data=[other]))
    with pytest.raises(InputError, match=r"train image 022002\.png is also in .* split val"):
        trainer.check_data()
    missing = tmp_path / "nothing"
    args = ["train", "--data", str(shapes), "--add-data", str(missing), "--model-config", str(tiny_yaml)]
    result = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "cli"), "--dry-run"])
    assert isinstance(result.exception, InputError) and f"--add-data {missing}: not a folder" in str(result.exception)
