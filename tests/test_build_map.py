"""build-map: the staged runner on analytic frames, and the command end to end (sample session, RealSense bag)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import rasterio
import yaml
from map_scenes import StepScene, pitched_rotation
from scipy import ndimage
from source_fixtures import semcli_exit, semcli_run
from test_map_outputs import decode_map_server, grid_map_position, read_mcap

from semcli.classes import SemanticClass
from semcli.config import REPO_ROOT, load_build_map_config
from semcli.errors import InputError
from semcli.frame import Frame, ImuSample
from semcli.geometry import CameraIntrinsics, RigidTransform
from semcli.pipeline.export import OUTPUT_FILES
from semcli.pipeline.run import SKIP_NO_COLOR, SKIP_NO_IMU, SKIP_NO_LABELS, SKIP_NO_POSE, map_geometry, run_pipeline
from semcli.pipeline.segment import RecordedSegmenter
from semcli.pipeline.timing import STAGES
from semcli.pipeline.traversability import terrain

H, PITCH, STEP_X, RISER = 1.0, math.radians(40.0), 2.0, 0.15
K = CameraIntrinsics(width=320, height=240, fx=200.0, fy=200.0, cx=159.5, cy=119.5)


SCENE = StepScene(camera_height=H, pitch=PITCH, step_x=STEP_X, step_height=RISER)


def _rotation() -> np.ndarray:
    """R_map_color of the scene's camera: looking along +x, pitched down by PITCH."""
    return pitched_rotation(PITCH)


def _frames(poses: list[RigidTransform | None]) -> list[Frame]:
    """The step scene's exact frame (ray cast from (0, 0, H)) once per pose, carrying that pose (or none)."""
    frame = SCENE.frame(K)
    return [replace(frame, index=i, stamp_ns=i * 66_000_000, pose=pose) for i, pose in enumerate(poses)]


def _config(**pose: object):
    overrides = {
        "map": {"size": [6.0, 6.0], "resolution": 0.05, "center": [2.5, 0.0]},
        "cloud": {"min_depth": 0.1, "max_depth": 8.0},
        "pose": {"height": H, "pitch_deg": 40.0, "roll_deg": 0.0, **pose},
    }
    return load_build_map_config(overrides=overrides)


def _check_step_map(result) -> None:
    emap = result.emap
    xs, ys = emap.geometry.cell_centres()
    near = np.abs(ys) < 0.5
    floor = near[:, None] & ((xs > 0.8) & (xs < STEP_X - 0.1))[None, :]
    tread = near[:, None] & ((xs > STEP_X + 0.1) & (xs < 3.0))[None, :]
    assert floor.sum() > 200 and tread.sum() > 100
    assert np.all(emap.count[floor] > 0) and np.all(emap.count[tread] > 0)
    np.testing.assert_allclose(emap.height[floor], 0.0, atol=1e-4)
    np.testing.assert_allclose(emap.height[tread], RISER, atol=1e-4)
    classes = result.classes()
    assert np.all(classes[floor] == SemanticClass.GROUND)
    assert np.all(classes[tread] == SemanticClass.STAIRS)
    assert result.durations_ns.shape == (result.frames_mapped, len(STAGES))
    assert np.all(result.durations_ns > 0)


def test_runner_maps_a_step_from_tf_poses_and_skips_frames_without() -> None:
    pose = RigidTransform(_rotation(), np.array([0.0, 0.0, H]))
    frames = _frames([pose, None, pose, pose])
    result = run_pipeline(frames, _config(source="tf"), RecordedSegmenter())
    assert (result.frames_read, result.frames_mapped) == (4, 3)
    assert result.skipped == {SKIP_NO_POSE: 1}
    np.testing.assert_allclose(result.trajectory, [[0.0, 0.0, H]] * 3)
    _check_step_map(result)


def test_static_pose_gives_the_same_map() -> None:
    result = run_pipeline(_frames([None, None]), _config(source="static"), RecordedSegmenter())
    assert result.frames_mapped == 2 and result.skipped == {}
    _check_step_map(result)


def _two_thirds_person(frame: Frame, pose: RigidTransform | None = None) -> np.ndarray:
    """A 'model' that labels two pixels in three of the step scene person and leaves the rest as recorded."""
    labels = frame.ground_truth.class_image.copy()
    v, u = np.indices(labels.shape)
    labels[(u + v) % 3 != 0] = SemanticClass.PERSON
    return labels


def test_the_run_s_class_layer_gives_the_cells_of_a_person_on_the_floor_by_fusion_dynamic_share() -> None:
    """Person points at the floor's height are not above it by dynamic_top_margin, so the floor's points keep their
    votes: each floor cell holds about 2/3 person and 1/3 ground evidence, the person's by the default dynamic_share
    (0.5), obstacle without it (the closing off in both, so that the share alone decides)."""
    cfg = _config(source="static")
    assert cfg.fusion.dynamic_share == 0.5
    cfg = cfg.model_copy(update={"fusion": cfg.fusion.model_copy(update={"dynamic_closing": 0.0})})
    off_cfg = cfg.model_copy(update={"fusion": cfg.fusion.model_copy(update={"dynamic_share": None})})
    on = run_pipeline(_frames([None, None]), cfg, _two_thirds_person).classes()
    off = run_pipeline(_frames([None, None]), off_cfg, _two_thirds_person).classes()
    seen = on != 255
    changed = on != off
    assert seen.sum() > 1000
    assert np.mean(on[seen] == SemanticClass.PERSON) > 0.95
    assert np.mean(changed[seen]) > 0.8  # the rest: cells of few pixels, above 80% person or below the share
    assert np.all(on[changed] == SemanticClass.PERSON) and np.all(off[changed] == SemanticClass.OBSTACLE)


def _person_stripes(frame: Frame, pose: RigidTransform | None = None) -> np.ndarray:
    """A 'model' that labels every other band of 6 pixel columns of the step scene person."""
    labels = frame.ground_truth.class_image.copy()
    labels[:, (np.arange(labels.shape[1]) // 6) % 2 == 0] = SemanticClass.PERSON
    return labels


def test_the_run_s_class_layer_closes_the_floor_between_a_person_s_cells_by_fusion_dynamic_closing() -> None:
    """Bands of person pixels map to bands of person cells; the floor and tread cells between them that a closing
    of half-width dynamic_closing (0.04 m: 1 cell of 5 cm) adds become person, and no other cell changes."""
    cfg = _config(source="static")
    assert cfg.fusion.dynamic_closing == 0.04 and cfg.map.resolution == 0.05
    result = run_pipeline(_frames([None, None]), cfg, _person_stripes)
    rules = {"merge_walkable": True, "dynamic": [SemanticClass.PERSON], "dynamic_share": 0.5}
    unclosed = result.emap.classes(0.8, **rules)
    closed = result.classes()
    changed = closed != unclosed
    assert changed.sum() > 500
    assert np.all(closed[changed] == SemanticClass.PERSON)
    assert np.all(np.isin(unclosed[changed], [SemanticClass.GROUND, SemanticClass.STAIRS]))
    np.testing.assert_array_equal(closed, result.emap.classes(0.8, **rules, dynamic_closing=0.04))
    still = cfg.model_copy(update={"fusion": cfg.fusion.model_copy(update={"dynamic_classes": ()})})
    static = run_pipeline(_frames([None, None]), still, _person_stripes)  # no dynamic class: neither rule
    np.testing.assert_array_equal(static.classes(), static.emap.classes(0.8, merge_walkable=True))
    assert np.count_nonzero(static.classes() == SemanticClass.PERSON) > 500


def test_imu_pose_from_gravity_gives_the_same_map() -> None:
    """At rest the accelerometer reads +g along map z; expressed in the color optical frame that is R^T (0, 0, g)."""
    frames = _frames([None, None, None])
    gravity = _rotation().T @ np.array([0.0, 0.0, 9.81])
    for f in frames[1:]:
        f.imu = [ImuSample(f.stamp_ns - k * 5_000_000, gravity, np.zeros(3)) for k in range(3)]
    result = run_pipeline(frames, _config(source="imu", pitch_deg=0.0), RecordedSegmenter())
    assert result.skipped == {SKIP_NO_IMU: 1} and result.frames_mapped == 2
    _check_step_map(result)


def test_frame_step_and_limit_and_no_pose_error() -> None:
    pose = RigidTransform(_rotation(), np.array([0.0, 0.0, H]))
    cfg = load_build_map_config(overrides={"frames": {"step": 2, "max": 2}, "map": {"resolution": 0.1}})
    result = run_pipeline(_frames([pose] * 5), cfg, RecordedSegmenter())
    assert (result.frames_read, result.frames_mapped) == (2, 2)
    no_pose = r"s\.mcap: none of its 2 frames could be mapped \(no pose on /tf\) \(use --pose static"
    with pytest.raises(InputError, match=no_pose):
        run_pipeline(_frames([None, None]), _config(source="tf"), RecordedSegmenter(), session="s.mcap")


def test_frames_without_recorded_labels_are_skipped_and_counted() -> None:
    """A cut-off recording can lose the labels of its last frame: that frame is skipped, not the run."""
    frames = _frames([None, None, None])
    frames[2] = replace(frames[2], ground_truth=None)
    result = run_pipeline(frames, _config(source="static"), RecordedSegmenter())
    assert result.frames_mapped == 2 and result.skipped == {SKIP_NO_LABELS: 1}
    _check_step_map(result)
    unlabelled = [replace(f, ground_truth=None) for f in frames]
    with pytest.raises(
        InputError,
        match=r"s\.mcap: none of its 3 frames could be mapped \(no recorded labels\) \(use --segmenter model",
    ):
        run_pipeline(unlabelled, _config(source="static"), RecordedSegmenter(), session="s.mcap")


def test_auto_map_centre_lies_ahead_of_the_first_camera() -> None:
    cfg = load_build_map_config(overrides={"map": {"size": [6.0, 4.0], "resolution": 0.05, "center": "auto"}})
    g = map_geometry(cfg.map, RigidTransform(_rotation(), np.array([1.0, 2.0, H])))
    assert (g.rows, g.cols) == (80, 120)
    # a quarter of the smaller side (1 m) ahead along +x: centre (2, 2) -> origin (2 - 3, 2 - 2)
    assert g.origin_xy == pytest.approx((-1.0, 0.0))


# The command ---------------------------------------------------------------------------------------------


_main = semcli_exit
_semcli = semcli_run


def _one_line_error(result: tuple[int, str, str], *needles: str) -> None:
    code, _, err = result
    assert code == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error:")
    for n in needles:
        assert n in lines[0]


def test_bad_input_is_one_line_exit_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    run = lambda *a: _semcli(capsys, "build-map", *a)  # noqa: E731
    _one_line_error(run(str(tmp_path / "missing.mcap")), "missing.mcap", "not found")
    bad = tmp_path / "bad.yaml"
    bad.write_text("fusion:\n  class_dominance: 2\n")
    session = tmp_path / "s.mcap"
    session.write_bytes(b"not a recording")
    _one_line_error(run(str(session), "--config", str(bad)), "bad.yaml: fusion.class_dominance:")
    _one_line_error(run(str(session), "--set", "map.sise=3"), "map.sise: unknown key")
    _one_line_error(run(str(session), "--pose", "gps"), "pose.source")
    _one_line_error(run(str(session)), "s.mcap")
    _one_line_error(run(str(session), "--out", str(bad / "map")), "bad.yaml: is a file, not a folder")  # before reading


@pytest.fixture(scope="module")
def random_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained, small YOLACT checkpoint: enough to drive the model segmenter through the pipeline."""
    torch = pytest.importorskip("torch")
    from semcli.segmentation.config import load_model_config
    from semcli.segmentation.yolact import build_model

    cfg = load_model_config("yolact_res2net_lite").model_copy(update={"input_size": 128})
    torch.manual_seed(0)
    model = build_model(cfg, 4)
    path = tmp_path_factory.mktemp("ckpt") / "random.pt"
    classes = ["ground", "stairs", "person", "door"]
    torch.save({"model": model.state_dict(), "model_config": cfg.model_dump(mode="json"), "classes": classes}, path)
    return path


def test_realsense_bag_with_a_static_pose(
    realsense_bag: Path, random_checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "rs"
    args = ["--pose", "static", "--set", "pose.height=0.8", "--segmenter", "model", "--model", str(random_checkpoint)]
    code, stdout, err = _semcli(capsys, "build-map", str(realsense_bag), *args, "--out", str(out), "--ply")
    assert code == 0, err
    assert "Update rate" in stdout
    for name in OUTPUT_FILES:
        assert (out / name).is_file(), name
    report = json.loads((out / "report.json").read_text())
    # 2 depth frames, 1 color frame: the depth frame without color cannot be segmented by the model.
    assert report["frames"]["read"] == 2 and report["frames"]["mapped"] == 1
    assert report["frames"]["skipped"] == {SKIP_NO_COLOR: 1}
    assert report["accuracy"] is None and report["coverage"]["observed_cells"] > 1000
    with rasterio.open(out / "map.tif") as ds:
        count = ds.read(3)
        assert count.sum() > 0 and ds.descriptions[0] == "elevation"
    with rasterio.open(out / "classes.tif") as ds:
        assert set(np.unique(ds.read(1))) <= {1, 2, 3, 4, 5, 255}
    timing = json.loads((out / "timing.json").read_text())
    assert timing["frames"] == 1 and set(timing["stages"]) == set(STAGES)
    import open3d as o3d

    cloud = o3d.io.read_point_cloud(str(out / "clouds" / "frame_000000.ply"))
    assert len(cloud.points) > 10_000


SAMPLE_SESSION = REPO_ROOT / "sample_data" / "session.mcap"


@pytest.fixture(scope="module")
def sample_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shipped sample session mapped once with its recorded labels (the default command, like `make demo`)."""
    if not SAMPLE_SESSION.is_file():
        pytest.skip(f"sample session not found at {SAMPLE_SESSION} (make sample-data)")
    out = tmp_path_factory.mktemp("sample") / "map"
    assert _main("build-map", "--segmenter", "recorded", "--out", str(out), "--quiet") == 0
    return out


def test_sample_session_meets_the_accuracy_targets(sample_map: Path) -> None:
    targets = yaml.safe_load((REPO_ROOT / "configs" / "targets.yaml").read_text())["sample_session"]
    report = json.loads((sample_map / "report.json").read_text())
    acc = report["accuracy"]
    assert acc is not None, "the sample session carries ground truth"
    assert acc["floor"]["cells"] > 1000 and acc["tread"]["cells"] > 300
    assert acc["floor"]["mean_abs_m"] <= targets["floor_height_mae_m"]
    assert acc["tread"]["mean_abs_m"] <= targets["tread_height_mae_m"]
    assert acc["stair_edges"]["mean_abs_m"] <= targets["stair_edge_mae_m"]
    assert acc["floor"]["rmse_m"] <= targets["floor_height_rmse_m"]  # includes the cells the walking person crossed
    assert acc["floor_and_tread"]["within_2sigma"] >= targets["within_2sigma_min"]  # exact poses: conservative
    assert acc["semantic_accuracy"] >= targets["semantic_cell_accuracy"]
    assert report["frames"]["mapped"] == report["frames"]["in_session"]
    for name in OUTPUT_FILES:
        assert (sample_map / name).is_file(), name


def _sample_layers(sample_map: Path) -> dict[str, np.ndarray]:
    with np.load(sample_map / "map.npz") as npz:
        return {k: npz[k] for k in npz.files}


def _beyond(mask: np.ndarray, distance_m: float, res: float) -> np.ndarray:
    """Cells of ``mask`` farther than ``distance_m`` from every cell outside it."""
    return mask & (ndimage.distance_transform_edt(mask) * res > distance_m)


def test_sample_session_traversability_stairs_floor_walls(sample_map: Path) -> None:
    """Max step 0.2 m (the default): the 15 cm staircase is traversable; 0.1 m: it is not. The floor is
    traversable, walls and crates are not. Regions from the scene's ground truth, away from their borders."""
    d = _sample_layers(sample_map)
    res = float(d["resolution"])
    gt_h, gt_c = d["ground_truth_height"], d["ground_truth_classes"]
    observed = d["classes"] != 255
    robot = load_build_map_config().robot
    assert robot.max_step == 0.2
    reach = robot.footprint_radius + robot.step_radius
    stairs = _beyond(gt_c == SemanticClass.STAIRS, reach, res) & observed
    floor = _beyond((gt_c == SemanticClass.GROUND) & (gt_h == 0), reach + 0.05, res) & observed
    walls = (gt_c == SemanticClass.OBSTACLE) & (gt_h > 1.0) & observed
    crates = (gt_c == SemanticClass.OBSTACLE) & (gt_h > 0.3) & (gt_h < 1.0)  # in the map's box, if any
    assert stairs.sum() > 800 and floor.sum() > 10_000 and walls.sum() > 500
    trav = d["traversable"]
    assert trav[stairs].mean() > 0.99
    # 99.05% (96.1% when the walking person's points were fused as heights, fusion.dynamic_classes: [], their trail a
    # row of bumps); the rest lie at blurred edges and beside the trail's person-labelled cells
    assert trav[floor].mean() > 0.98
    # 4 of 1,146 observed wall cells are traversable: boundary cells where the map saw only the floor beside the wall
    assert trav[walls].mean() < 0.01
    assert not trav[crates].any()  # the camera never sees the crates (behind its start): unknown or off the map
    low = terrain(d["elevation_inpainted"], d["classes"], res, robot.model_copy(update={"max_step": 0.1}))
    assert not low.traversable[stairs].any()
    assert low.traversable[floor].mean() > 0.9
    np.testing.assert_array_equal(terrain(d["elevation_inpainted"], d["classes"], res, robot).traversable, trav)
    report = json.loads((sample_map / "report.json").read_text())
    assert report["terrain"]["traversable_cells"] == int(trav.sum())
    assert report["terrain"]["inpainted_cells"] == int(d["inpainted"].sum())


def test_sample_session_map_mcap_matches_the_npz(sample_map: Path) -> None:
    d = _sample_layers(sample_map)
    topics = read_mcap(sample_map / "map.mcap")
    msg, _ = topics["/elevation_map"]
    assert list(msg.layers) == [
        *("elevation", "variance", "classes", "traversability", "color"),
        *("elevation_inpainted", "inpainted", "slope", "step", "roughness"),
    ]
    rows, cols = d["height"].shape
    res, (x0, y0) = float(d["resolution"]), d["origin_xy"]
    assert (msg.info.resolution, msg.info.length_x, msg.info.length_y) == pytest.approx((res, cols * res, rows * res))
    assert (msg.info.pose.position.x, msg.info.pose.position.y) == pytest.approx(
        (x0 + cols * res / 2, y0 + rows * res / 2)
    )
    classes = np.where(d["classes"] == 255, np.nan, d["classes"])
    traversability = np.where(d["classes"] == 255, np.nan, d["traversable"])
    expected = {"elevation": d["height"], "variance": d["variance"], "classes": classes}
    expected |= {"traversability": traversability, "inpainted": d["inpainted"], "step": d["step"]}
    rng = np.random.default_rng(0)
    observed_rows, observed_cols = np.nonzero(d["classes"] != 255)
    pick = rng.choice(len(observed_rows), 500, replace=False)
    for name, layer in zip(msg.layers, msg.data, strict=True):
        if name not in expected:
            continue
        matrix = np.asarray(layer.data).reshape(rows, cols).T  # column-major (cols along x) x (rows along y)
        for r, c in zip(observed_rows[pick], observed_cols[pick], strict=True):
            i, j = cols - 1 - c, rows - 1 - r  # the grid_map index whose centre is this cell's centre
            x, y = grid_map_position(i, j, msg)
            assert (x, y) == pytest.approx((x0 + (c + 0.5) * res, y0 + (r + 0.5) * res))
            np.testing.assert_equal(matrix[i, j], np.float32(expected[name][r, c]))
    path, _ = topics["/camera_path"]
    positions = [[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in path.poses]
    np.testing.assert_allclose(positions, d["trajectory"])


def test_sample_session_navigation_map_matches_the_npz(sample_map: Path) -> None:
    d = _sample_layers(sample_map)
    meta = yaml.safe_load((sample_map / "navigation.yaml").read_text())
    cells = decode_map_server(sample_map / meta["image"], meta)
    assert meta["origin"][:2] == pytest.approx(d["origin_xy"].tolist()) and meta["resolution"] == d["resolution"]
    expected = np.where(d["traversable"], 0, np.where(d["classes"] == 255, -1, 100))
    np.testing.assert_array_equal(cells, expected)


@pytest.fixture(scope="module")
def noisy_accuracy(tmp_path_factory: pytest.TempPathFactory) -> list[dict]:
    """report.json's accuracy of small sample-type sessions, one per seed of targets.yaml, whose /tf carries pose
    error and whose depth has the stereo error model (the generator's, not the estimator's), rendered once per test
    session and mapped with their recorded labels and the registration."""
    from semcli.synth.noise import STEREO_NOISE, PoseError
    from semcli.synth.session import SessionSpec, write_session

    spec = yaml.safe_load((REPO_ROOT / "configs" / "targets.yaml").read_text())["noisy_session"]["session"]
    folder = tmp_path_factory.mktemp("noisy")
    pose_error = PoseError(spec["rotation_std_deg"], spec["translation_std_m"])
    accuracy = []
    for seed in spec["seeds"]:
        session, out = folder / f"noisy{seed}.mcap", folder / f"map{seed}"
        write_session(
            session,
            SessionSpec(
                seed=seed, frames=spec["frames"], fps=spec["fps"], width=spec["width"], height=spec["height"],
                depth_noise=STEREO_NOISE, pose_error=pose_error,
            ),
        )  # fmt: skip
        args = ("--segmenter", "recorded", "--set", "fusion.registration=true", "--out", str(out), "--quiet")
        assert _main("build-map", str(session), *args) == 0
        accuracy.append(json.loads((out / "report.json").read_text())["accuracy"])
    return accuracy


def test_noisy_sessions_heights_are_accurate_and_their_variance_honest(noisy_accuracy: list[dict]) -> None:
    """Pose error (0.2°, 1 cm per frame) and correlated depth noise with flying pixels and holes, over several
    seeds (each a draw of the frames' mean pose error, which no session observes): the mean floor, tread and stair
    edge errors within their targets, the reported variance neither over- nor under-confident on the mean, and no
    seed badly overconfident."""
    targets = yaml.safe_load((REPO_ROOT / "configs" / "targets.yaml").read_text())["noisy_session"]
    for acc in noisy_accuracy:
        assert acc["floor"]["cells"] > 1000 and acc["tread"]["cells"] > 300 and acc["stair_edges"]["cells"] > 300
        assert acc["floor_and_tread"]["within_2sigma"] >= targets["within_2sigma_min"]

    def mean(part: str, figure: str) -> float:
        return float(np.mean([acc[part][figure] for acc in noisy_accuracy]))

    assert mean("floor", "mean_abs_m") <= targets["floor_height_mae_m"]
    assert mean("floor", "rmse_m") <= targets["floor_height_rmse_m"]
    assert mean("tread", "mean_abs_m") <= targets["tread_height_mae_m"]
    assert mean("stair_edges", "mean_abs_m") <= targets["stair_edge_mae_m"]
    lo, hi = targets["within_2sigma"]
    assert lo <= mean("floor_and_tread", "within_2sigma") <= hi
    assert mean("floor_and_tread", "within_1sigma") >= targets["within_1sigma_min"]


def test_sample_session_unbounded_map_equals_the_12_m_box(sample_map: Path, tmp_path: Path) -> None:
    """The default unbounded (tiled) map holds the same cells and values as the former 12 m box (map.size bound),
    placed in the box by the geometry of each file; the accuracy report is the same."""
    boxed = tmp_path / "boxed"
    assert (
        _main("build-map", "--segmenter", "recorded", "--set", "map.size=[12.0,12.0]", "--out", str(boxed), "--quiet")
        == 0
    )
    free, box = _sample_layers(sample_map), _sample_layers(boxed)
    assert box["height"].shape == (600, 600) and free["height"].shape[0] < 600
    res = float(box["resolution"])
    r0, c0 = (round(v) for v in (free["origin_xy"][::-1] - box["origin_xy"][::-1]) / res)
    rows, cols = free["height"].shape
    window = np.s_[r0 : r0 + rows, c0 : c0 + cols]
    outside = np.ones(box["count"].shape, bool)
    outside[window] = False
    assert not box["count"][outside].any()  # the box observed nothing beyond the tiles
    for name in ("height", "variance", "count", "class_evidence", "classes", "traversable", "elevation_inpainted"):
        np.testing.assert_array_equal(free[name], box[name][window], err_msg=name)
    acc_free = json.loads((sample_map / "report.json").read_text())["accuracy"]
    acc_box = json.loads((boxed / "report.json").read_text())["accuracy"]
    assert {k: v for k, v in acc_free.items() if k != "coverage"} == {
        k: v for k, v in acc_box.items() if k != "coverage"
    }
