"""The gravity-aware head's inputs: heights and surface orientation from a depth grid and the up vector, against
analytic planes seen by a tilted camera; the up vector a synthetic data set records against its own depth; the
training corruption of the up vector; the head reading the channels."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from seg_shapes import tiny_head_checkpoint, write_tiny_model_config

from semcli.classes import SemanticClass
from semcli.errors import InputError
from semcli.geometry import CameraIntrinsics, RigidTransform
from semcli.pipeline.pose import static_pose
from semcli.segmentation.augment import GRAVITY_DROP, GRAVITY_TILT_DEG, corrupt_up
from semcli.segmentation.config import SemanticHeadConfig, load_model_config
from semcli.segmentation.data import CocoSegmentation
from semcli.segmentation.preprocess import (
    GRAVITY_FEATURES,
    NORMAL_SPAN,
    depth_grid,
    depth_grid_size,
    gravity_grid,
    resize_mask,
)
from semcli.segmentation.semantic_head import DEPTH_CHANNELS, DenseSemanticHead
from semcli.segmentation.trainer import TrainConfig, Trainer, model_from_checkpoint, with_semantic_head
from semcli.segmentation.yolact import build_model
from semcli.synth.dataset import DatasetSpec, write_dataset

CLASSES = ["ground", "stairs", "person", "door"]
G, WIDTH, HEIGHT = 48, 96, 72
CAMERA = CameraIntrinsics(WIDTH, HEIGHT, 70.0, 70.0, 47.5, 35.5)
FIRST_DEPTH_CONV = "semantic.depth.0.weight"
"""The model state key of the depth branch's first conv, the one that reads the input channels."""


def _cell_rays(camera: CameraIntrinsics = CAMERA) -> np.ndarray:
    """(G, G, 3) camera-frame rays (z = 1) through the grid's cell centres, the image stretched to the grid."""
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    centres = np.arange(G) + 0.5
    u, v = centres * WIDTH / G - 0.5, centres * HEIGHT / G - 0.5
    x, y = np.meshgrid((u - cx) / fx, (v - cy) / fy)
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def _plane_depth(
    pose: RigidTransform, normal: np.ndarray, offset: float, camera: CameraIntrinsics = CAMERA
) -> np.ndarray:
    """(G, G) depth (z along the optical axis) where each cell's ray meets the map plane n·p = offset, 0 where it
    meets it behind the camera or not at all."""
    rays = _cell_rays(camera) @ pose.rotation.T  # in the map frame, one unit of depth each
    along = rays @ normal
    t = (offset - pose.translation @ normal) / np.where(np.abs(along) > 1e-9, along, np.nan)
    return np.nan_to_num(np.where(t > 0, t, 0.0)).astype(np.float32)


def test_floor_seen_from_a_pitched_rolled_camera_is_level_at_minus_its_height() -> None:
    pose = static_pose(0.8, math.radians(12.0), math.radians(10.0))
    depth = _plane_depth(pose, np.array([0.0, 0.0, 1.0]), 0.0)
    known = depth > 0
    assert 0.3 < known.mean() < 0.9  # the horizon crosses the view
    out = gravity_grid(depth, pose.up, CAMERA)
    assert out.shape == (GRAVITY_FEATURES, G, G)
    np.testing.assert_array_equal(out[0], known)
    np.testing.assert_allclose(out[1][known], -0.8, atol=1e-5)
    normal_known = out[3] > 0
    assert normal_known.sum() > 0.8 * known[NORMAL_SPAN:-NORMAL_SPAN, NORMAL_SPAN:-NORMAL_SPAN].sum()
    np.testing.assert_allclose(out[2][normal_known], 1.0, atol=1e-5)
    assert not out[1:][:, ~known].any()


def _whole(surface: np.ndarray) -> np.ndarray:
    """Cells on ``surface`` whose NORMAL_SPAN neighbours along x and y are on it too (their normal is its own)."""
    s = NORMAL_SPAN
    out = np.zeros_like(surface)
    out[s:-s, s:-s] = (
        surface[s:-s, s:-s]
        & surface[s:-s, 2 * s :]
        & surface[s:-s, : -2 * s]
        & surface[2 * s :, s:-s]
        & surface[: -2 * s, s:-s]
    )
    return out


def test_riser_ahead_is_vertical_and_its_cells_have_their_map_height() -> None:
    pose = static_pose(0.5, math.radians(15.0), math.radians(-6.0))
    ahead = pose.rotation[:, 2].copy()
    ahead[2] = 0.0
    ahead /= np.linalg.norm(ahead)  # a wall 2 m ahead along the camera's horizontal view, facing it
    floor = _plane_depth(pose, np.array([0.0, 0.0, 1.0]), 0.0)
    wall = _plane_depth(pose, ahead, 2.0 + pose.translation @ ahead)
    depth = np.where((wall > 0) & ((floor == 0) | (wall < floor)), wall, floor)
    out = gravity_grid(depth, pose.up, CAMERA)
    points = _cell_rays() * depth[..., None] @ pose.rotation.T + pose.translation  # map-frame points
    np.testing.assert_allclose(out[1][depth > 0], points[depth > 0][:, 2] - 0.5, atol=1e-5)
    on_wall = (depth == wall) & (depth > 0)
    on_floor = (depth == floor) & (depth > 0) & ~on_wall
    whole_wall, whole_floor = _whole(on_wall), _whole(on_floor)
    assert whole_wall.sum() > 100 and whole_floor.sum() > 100
    np.testing.assert_allclose(out[2][whole_wall], 0.0, atol=1e-5)
    np.testing.assert_allclose(out[2][whole_floor], 1.0, atol=1e-5)


def test_a_floor_rendered_per_pixel_and_averaged_onto_the_grid_is_level_at_minus_the_camera_height() -> None:
    """The whole path of a frame: a D455-like camera's per-pixel floor depth (CameraIntrinsics' own rays, pixel
    centres at integers) averaged onto the lite model's 80x80 grid by depth_grid, then gravity_grid: a half-cell
    slip of the grid's pixel coordinates would tilt the floor and shift its height by centimetres."""
    k = CameraIntrinsics.from_hfov(424, 240, 90.0)
    pose = static_pose(0.6, math.radians(30.0), math.radians(4.0))
    rays = k.pixel_rays() @ pose.rotation.T  # (H, W, 3) map-frame rays of unit depth
    depth = np.where(rays[..., 2] < -1e-6, -0.6 / np.minimum(rays[..., 2], -1e-6), 0.0).astype(np.float32)
    depth[depth > 6.0] = 0.0  # the far floor, where a cell's mean depth no longer stands for its centre's
    grid = depth_grid(depth, 320)
    out = gravity_grid(grid, pose.up, k)
    near = (grid > 0) & (grid < 3.0)
    assert near.sum() > 2000
    np.testing.assert_allclose(out[1][near], -0.6, atol=0.003)
    level = _whole(near)
    assert np.percentile(out[2][level], 1) > 0.9995


def test_without_up_or_camera_every_channel_is_zero() -> None:
    depth = np.full((G, G), 2.0, np.float32)
    assert not gravity_grid(depth, None, CAMERA).any()
    assert not gravity_grid(depth, np.array([0.0, -1.0, 0.0]), None).any()
    assert not gravity_grid(depth, np.array([np.nan, -1.0, 0.0]), CAMERA).any()
    assert not gravity_grid(depth, np.zeros(3), CAMERA).any()


def test_corrupt_up_withholds_a_share_and_tilts_the_rest_by_the_imu_error() -> None:
    up = np.array([0.1, -0.9, -0.4])
    up /= np.linalg.norm(up)
    draws = [corrupt_up(up, np.random.default_rng([5, i])) for i in range(4000)]
    kept = [d for d in draws if d is not None]
    assert abs(1 - len(kept) / len(draws) - GRAVITY_DROP) < 0.02
    np.testing.assert_allclose(np.linalg.norm(kept, axis=1), 1.0, atol=1e-12)
    tilt = np.degrees(np.arccos(np.clip(np.asarray(kept) @ up, -1.0, 1.0)))
    # two independent axes of σ each: the tilt is Rayleigh distributed, E[tilt²] = 2σ²
    assert np.sqrt(np.mean(tilt**2)) == pytest.approx(math.sqrt(2) * GRAVITY_TILT_DEG, rel=0.05)


def test_a_gravity_aware_head_reads_the_channels_and_runs_without_them() -> None:
    torch.manual_seed(0)
    cfg = SemanticHeadConfig(convs=1, channels=8, depth_inputs=True, gravity_inputs=True)
    head = DenseSemanticHead(16, cfg, 4, "group").eval()
    pyramid = [torch.randn(1, 16, 8 // 2**i, 8 // 2**i) for i in range(3)]
    inputs = torch.zeros(1, 1 + GRAVITY_FEATURES, 16, 16)
    inputs[:, 0] = 2.0
    with torch.no_grad():
        level = head(pyramid, inputs)
        inputs[:, 1], inputs[:, 2], inputs[:, 3], inputs[:, 4] = 1.0, -0.6, 1.0, 1.0
        floor = head(pyramid, inputs)
        none = head(pyramid, None)
    assert level.shape == floor.shape == none.shape == (1, 5, 16, 16)
    assert not torch.allclose(level, floor)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small wide-domain data set as `semcli synth --dataset` writes it."""
    root = tmp_path_factory.mktemp("gravity_set")
    write_dataset(root, DatasetSpec(seed=9, split=(10, 0, 0), width=424, height=240))
    return root


def test_a_data_set_records_the_up_vector_its_depth_agrees_with(rendered: Path) -> None:
    tmp_path = rendered
    data = CocoSegmentation(tmp_path, "train", CLASSES, 320, depth=True, gravity=True)
    assert data.has_gravity
    below = 0
    for i in range(len(data)):
        info = data.coco.imgs[data.image_ids[i]]
        inputs = data[i][1]["depth"].numpy()
        assert inputs.shape[0] == 1 + GRAVITY_FEATURES
        labels = np.array(Image.open(tmp_path / "labels" / "train" / f"{Path(info['file_name']).stem}_class.png"))
        ground = (resize_mask(labels, inputs.shape[2], inputs.shape[1]) == SemanticClass.GROUND) & (inputs[4] > 0)
        if ground.sum() < 50:
            continue
        assert np.median(inputs[3][ground]) > 0.99  # the floor and landings are level
        if info["view"] == "below":  # standing on the floor at z = 0: the floor lies the camera's height below it
            below += 1
            assert np.mean(np.abs(inputs[2][ground] + info["camera_height"]) < 0.03) > 0.9
    assert below >= 2


def test_gravity_inputs_need_depth_inputs_and_every_record_to_say_which_way_is_up(
    rendered: Path, tmp_path: Path
) -> None:
    lite = load_model_config("yolact_res2net_lite")
    with pytest.raises(InputError, match=r"^--gravity-inputs: .*they need depth_inputs"):
        with_semantic_head(lite, 1, False, None, True)
    aware_cfg = with_semantic_head(lite, 1, True, None, True)
    assert not with_semantic_head(aware_cfg, None, False).semantic_head.gravity_inputs  # --no-depth-inputs drops both
    depth_only, aware = (
        build_model(with_semantic_head(lite, 1, True), 4),
        build_model(with_semantic_head(lite, 1, True, None, True), 4),
    )
    count = lambda model: sum(p.numel() for p in model.parameters())  # noqa: E731
    assert count(aware) - count(depth_only) == GRAVITY_FEATURES * (DEPTH_CHANNELS // 2) * 3 * 3  # the first conv's
    data = tmp_path / "data"
    shutil.copytree(rendered, data)
    tiny = write_tiny_model_config(tmp_path / "tiny.yaml")
    config = {"data": data, "out": tmp_path / "run", "model_name": str(tiny), "semantic_convs": 1}
    config |= {"depth_inputs": True, "gravity_inputs": True, "augment": False, "val_split": None, "check_data": False}
    assert Trainer(TrainConfig.model_validate(config)).train_set[0][1]["depth"].shape[0] == 1 + GRAVITY_FEATURES
    ann = data / "annotations" / "instances_train.json"
    coco = json.loads(ann.read_text())
    original = ann.read_text()
    for record, broken in ((3, {"up": None}), (4, {"pinhole": [70.0, 70.0, 47.5]})):  # missing; malformed
        coco = json.loads(original)
        coco["images"][record] = {k: v for k, v in {**coco["images"][record], **broken}.items() if v is not None}
        ann.write_text(json.dumps(coco))
        with pytest.raises(InputError, match=r"instances_train\.json: image records without 'up' and 'pinhole'"):
            Trainer(TrainConfig.model_validate(config))


def test_gravity_added_to_a_depth_aware_checkpoint_starts_as_its_head(tmp_path: Path) -> None:
    """--gravity-inputs on a depth-aware --from keeps its head: the new channels enter through zero weights, so the
    model's labels are the checkpoint's whatever the channels hold, and the weights that read them are trainable."""
    torch.manual_seed(0)
    source, cfg, ckpt = tiny_head_checkpoint(tmp_path, 1)
    model, aware = model_from_checkpoint(ckpt, CLASSES, frozen=True, gravity_inputs=True)
    assert aware.semantic_head.gravity_inputs
    size = cfg.input_size
    g = depth_grid_size(size)
    image, depth = torch.randn(1, 3, size, size), torch.rand(1, 1, g, g) + 1.0
    with torch.no_grad():
        expected = source(image, depth)["segm"]
        got = model.eval()(image, torch.cat([depth, torch.randn(1, GRAVITY_FEATURES, g, g)], dim=1))["segm"]
    torch.testing.assert_close(got, expected)
    first = dict(model.named_parameters())[FIRST_DEPTH_CONV]
    assert first.shape[1] == 4 + GRAVITY_FEATURES and not first[:, 4:].any()
    fresh, _ = model_from_checkpoint(ckpt, CLASSES, frozen=True, semantic_channels=16)  # any other change: a fresh head
    assert not torch.equal(dict(fresh.named_parameters())["semantic.classify.weight"], source.semantic.classify.weight)


def test_the_flipped_channels_are_those_of_the_mirrored_scene_with_the_principal_point_mirrored() -> None:
    """What --mirror relies on: the channels of a floor and an oblique wall seen from a rolled camera, flipped
    left-right, equal the channels of the flipped depth seen with cx -> W - 1 - cx and the up vector's x negated
    (the mirrored scene), to float precision."""
    pose = static_pose(0.7, math.radians(14.0), math.radians(8.0))
    normal = np.array([math.cos(0.6), math.sin(0.6), 0.0])  # a wall at an angle to the view: no symmetry to hide in
    camera = CameraIntrinsics(WIDTH, HEIGHT, 70.0, 70.0, 41.0, 35.5)  # off centre: its mirror is another camera
    floor = _plane_depth(pose, np.array([0.0, 0.0, 1.0]), 0.0, camera)
    wall = _plane_depth(pose, normal, 1.8 + pose.translation @ normal, camera)
    depth = np.where((wall > 0) & ((floor == 0) | (wall < floor)), wall, floor)
    mirrored = CameraIntrinsics(WIDTH, HEIGHT, camera.fx, camera.fy, WIDTH - 1 - camera.cx, camera.cy)
    up = pose.up * np.array([-1.0, 1.0, 1.0])
    flipped = gravity_grid(depth, pose.up, camera)[:, :, ::-1]
    seen = gravity_grid(np.ascontiguousarray(depth[:, ::-1]), up, mirrored)
    assert flipped[3].sum() > 0.5 * G * G and np.ptp(flipped[1][flipped[0] > 0]) > 0.5  # both surfaces in view
    np.testing.assert_allclose(seen, flipped, atol=1e-5)
    unmirrored = gravity_grid(np.ascontiguousarray(depth[:, ::-1]), up, camera)
    assert np.abs(unmirrored - flipped).max() > 0.05  # the principal point's mirror matters


def test_mirror_flips_half_the_samples_with_their_depth_inputs_the_same_way_each_run(rendered: Path) -> None:
    plain = CocoSegmentation(rendered, "train", CLASSES, 96, depth=True, gravity=True)
    flips = []
    for epoch in (0, 1):
        mirrored = CocoSegmentation(rendered, "train", CLASSES, 96, depth=True, gravity=True, mirror=True)
        mirrored.set_epoch(epoch)
        for i in range(len(plain)):
            (a, ta, _), (b, tb, _) = plain[i], mirrored[i]
            flipped = not torch.equal(a, b)
            expect = {k: v.flip(-1) if flipped else v for k, v in ta.items() if k in ("masks", "depth")}
            torch.testing.assert_close(b, a.flip(-1) if flipped else a, rtol=0, atol=0)
            for key, value in expect.items():
                torch.testing.assert_close(tb[key], value, rtol=0, atol=0, msg=key)
            boxes = ta["boxes"][:, [2, 1, 0, 3]] * torch.tensor([-1.0, 1.0, -1.0, 1.0]) + torch.tensor([1.0, 0, 1, 0])
            torch.testing.assert_close(tb["boxes"], boxes if flipped else ta["boxes"])
            torch.testing.assert_close(mirrored[i][0], b, rtol=0, atol=0)  # the same sample when read again
            flips.append(flipped)
    n = len(plain)
    assert 0 < sum(flips[:n]) < n and flips[:n] != flips[n:]  # some of each, and the epoch picks anew
    with pytest.raises(ValueError, match="already mirrors"):
        CocoSegmentation(rendered, "train", CLASSES, 96, train=True, mirror=True)
    with pytest.raises(InputError, match="--mirror"):  # before any model is built
        Trainer(TrainConfig.model_validate({"data": rendered, "out": rendered / "run", "mirror": True}))
