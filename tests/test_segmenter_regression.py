"""Users' regression run for the shipped segmenter (issue 8): the quality bars of configs/targets.yaml `segmenter`,
measured on a test set regenerated from a seed whose scenes were never in training (enough images that a bar is
stable), on the sample session's map, which `make demo` builds with this checkpoint, and on the maps of sessions
rendered with seeds and stair sizes never used in training (one of them recorded with raw, unregistered depth), and
on the real D435 bag of the shared data (a wall corner: no cell is floor or stairs)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from source_fixtures import readme_bag_pose, semcli_exit

from semcli.classes import SemanticClass
from semcli.config import REPO_ROOT

TARGETS = yaml.safe_load((REPO_ROOT / "configs" / "targets.yaml").read_text())["segmenter"]
CHECKPOINT = str(REPO_ROOT / TARGETS["checkpoint"])


@pytest.fixture(scope="module")
def unseen_scenes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """metrics.json of `semcli eval` on the regenerated test set (`semcli synth --dataset`, wide domain)."""
    spec = TARGETS["test_set"]
    folder = tmp_path_factory.mktemp("unseen")
    data, out = folder / "data", folder / "eval"
    split = f"0,0,{spec['images']}"
    assert semcli_exit("synth", "--dataset", str(data), "--seed", str(spec["seed"]), "--split", split) == 0
    assert semcli_exit("eval", "--model", CHECKPOINT, "--data", str(data), "--split", "test", "--out", str(out)) == 0
    return json.loads((out / "metrics.json").read_text())


def test_the_shipped_segmenter_keeps_its_quality_on_unseen_scenes(unseen_scenes: dict[str, Any]) -> None:
    bars = TARGETS["unseen_scenes"]
    assert unseen_scenes["images"] == TARGETS["test_set"]["images"]
    semantic = unseen_scenes["semantic"]
    assert semantic["pixel_accuracy"] >= bars["pixel_accuracy"]
    assert semantic["iou"]["ground"] >= bars["ground_iou"]
    assert semantic["iou"]["stairs"] >= bars["stairs_iou"]
    assert unseen_scenes["mask"]["map"] >= bars["mask_map"]
    assert unseen_scenes["box"]["map"] >= bars["box_map"]
    assert unseen_scenes["region_mask"]["map"] >= bars["region_map"]
    for name, bar in bars["region_ap50"].items():
        assert unseen_scenes["region_mask"]["per_class"][name]["AP50"] >= bar, name


def test_the_demo_map_made_with_the_shipped_segmenter_finds_the_floor_and_stairs(tmp_path: Path) -> None:
    """`make demo`'s run: build-map on the sample session with the default (model) segmenter, scored against the
    session's ground-truth class grid."""
    out = tmp_path / "demo"
    assert semcli_exit("build-map", "--model", CHECKPOINT, "--out", str(out)) == 0
    report = json.loads((out / "report.json").read_text())
    bars = TARGETS["demo_map"]
    assert report["config"]["segmenter"]["kind"] == "model"
    assert report["accuracy"]["semantic_accuracy"] >= bars["semantic_cell_accuracy"]
    assert report["accuracy"]["iou"]["ground"] >= bars["ground_iou"]
    assert report["accuracy"]["iou"]["stairs"] >= bars["stairs_iou"]
    assert report["segmenter_pixel_accuracy"] >= bars["segmenter_pixel_accuracy"]


UNSEEN = TARGETS["unseen_sessions"]
SESSIONS = [(*s, "aligned") for s in UNSEEN["sessions"]] + [(*s, "raw") for s in UNSEEN["raw_depth_sessions"]]


@pytest.mark.parametrize("session", SESSIONS, ids=lambda s: f"seed{s[0]}-{s[3]}")
def test_maps_of_unseen_sessions_find_the_staircase_and_beat_calling_everything_ground(
    tmp_path: Path, session: tuple[float, float, float, str]
) -> None:
    """An unseen staircase is labelled stairs in good part, and the class layer says more than "all floor": cell
    accuracy above the share of the map's observed cells whose true class is ground. A session recorded with raw
    depth gets the same bars: the map registers its depth to the color image for the depth-aware head."""
    seed, riser, tread, stream = session
    recording, out = tmp_path / "s.mcap", tmp_path / "map"
    argv = ["--seed", str(int(seed)), "--riser", str(riser), "--tread", str(tread), "--depth-stream", stream]
    assert semcli_exit("synth", "--out", str(recording), *argv) == 0
    assert semcli_exit("build-map", str(recording), "--model", CHECKPOINT, "--out", str(out)) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["inputs"]["depth"].startswith("raw" if stream == "raw" else "aligned")
    accuracy = report["accuracy"]
    layers = np.load(out / "map.npz")
    scored = (layers["classes"] != 255) & (layers["ground_truth_classes"] != 255)  # the cells accuracy scores
    assert int(scored.sum()) == accuracy["semantic_cells"]
    all_ground = float(np.mean(layers["ground_truth_classes"][scored] == 1))
    assert accuracy["iou"]["stairs"] >= UNSEEN["stairs_iou"]
    assert accuracy["semantic_accuracy"] > all_ground, (accuracy["semantic_accuracy"], all_ground)


def test_the_real_bag_s_walls_are_not_mapped_as_stairs(realsense_bag: Path, repo_root: Path, tmp_path: Path) -> None:
    """The README's bag command: the camera looks at a wall corner (0.35 and 1.83 m, no floor), so every cell should
    be obstacle; a wall mapped as stairs would send a robot up it."""
    bars = TARGETS["real_bag"]
    pose = [arg for k, v in readme_bag_pose(repo_root).items() for arg in ("--set", f"pose.{k}={v}")]
    out = tmp_path / "bag"
    argv = [str(realsense_bag), "--model", CHECKPOINT, "--pose", "static", *pose, "--out", str(out)]
    assert semcli_exit("build-map", *argv) == 0
    classes = np.load(out / "map.npz")["classes"]
    observed = classes[classes != 255]
    assert observed.size > 500
    shares = {c.name: float(np.mean(observed == c)) for c in (SemanticClass.STAIRS, SemanticClass.OBSTACLE)}
    assert shares["STAIRS"] <= bars["stairs_share_max"], shares
    assert shares["OBSTACLE"] >= bars["obstacle_share_min"], shares
