"""class_regions.py: the class image's regions as instances, against analytic geometry: a camera over a floor and
a landing 30 cm above it that meet in the image, rendered by ray-plane intersection; candidates where the head gives
a class a low probability; the head's probabilities against torch's own upsampling and softmax; `semcli eval`'s
region AP of a head that outputs the truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from torch.nn import functional

from semcli.geometry import CameraIntrinsics
from semcli.segmentation import evaluation
from semcli.segmentation.class_regions import CANDIDATE_PROBABILITY, class_regions, pixel_heights
from semcli.segmentation.config import load_model_config
from semcli.segmentation.data import CocoSegmentation
from semcli.segmentation.postprocess import Detections
from semcli.segmentation.semantic_head import class_probabilities

CLASSES = ["ground", "stairs", "person", "door"]
H, W = 40, 50
CAMERA = CameraIntrinsics(W, H, 50.0, 50.0, (W - 1) / 2, -20.0)  # every row looks down, 22-50 degrees
UP = np.array([0.0, -1.0, 0.0])  # level camera: up is -y in the optical frame
LANDING_ROWS = slice(10, 22)
FLOOR_ROWS = slice(22, 40)


def probabilities(labels: np.ndarray, probability: np.ndarray | float = 1.0) -> np.ndarray:
    """(H, W, 5) class probabilities in which each pixel's label (its channel) has ``probability`` and the
    background the rest: no other class has any, so no candidate but the labelled regions themselves."""
    out = np.zeros((*labels.shape, 5))
    p = np.broadcast_to(probability, labels.shape)
    np.put_along_axis(out, labels[..., None].astype(np.int64), p[..., None], axis=2)
    out[..., 0] += np.where(labels > 0, 1 - p, 0.0)
    return out


def plane_depth(rows: slice, height: float) -> np.ndarray:
    """Depth of the given rows' rays meeting the level plane ``height`` metres above the camera (z = h / (ray . up)
    for a ray (x/z, y/z, 1)), 0 elsewhere."""
    depth = np.zeros((H, W))
    rays = CAMERA.pixel_rays()
    depth[rows] = height / (rays[rows] @ UP)
    return depth


def landing_scene() -> tuple[np.ndarray, np.ndarray]:
    """Class image (ground everywhere below row 10, a person and a door above) and depth: a landing 0.7 m below
    the camera on rows 10-21 and the floor 1.0 m below on rows 22-39; the wall behind person and door at 3 m."""
    labels = np.zeros((H, W), np.uint8)
    labels[10:] = 1
    labels[0:10, 10:20] = 3
    labels[0:10, 30:40] = 4
    depth = plane_depth(LANDING_ROWS, -0.7) + plane_depth(FLOOR_ROWS, -1.0)
    depth[:10] = 3.0
    return labels, depth


def test_pixel_heights_are_the_planes_heights_and_nan_without_depth() -> None:
    _, depth = landing_scene()
    depth[0, 0] = 0.0
    heights = pixel_heights(depth, UP, CAMERA)
    np.testing.assert_allclose(heights[LANDING_ROWS], -0.7, atol=1e-9)
    np.testing.assert_allclose(heights[FLOOR_ROWS], -1.0, atol=1e-9)
    assert np.isnan(heights[0, 0]) and not np.isnan(heights[0, 1])


def test_a_landing_above_the_floor_is_its_own_ground_instance() -> None:
    labels, depth = landing_scene()
    probability = np.full((H, W), 0.5)
    probability[FLOOR_ROWS] = 0.9
    regions = class_regions(labels, probabilities(labels, probability), CLASSES, pixel_heights(depth, UP, CAMERA))
    found = {
        (CLASSES[c], tuple(b.tolist())): (s, m)
        for c, s, b, m in zip(regions.labels, regions.scores, regions.boxes, regions.masks, strict=True)
    }
    expected = {  # class, box x1 y1 x2 y2 -> rows, cols
        ("ground", (0, 10, W, 22)): (LANDING_ROWS, slice(0, W)),
        ("ground", (0, 22, W, 40)): (FLOOR_ROWS, slice(0, W)),
        ("person", (10, 0, 20, 10)): (slice(0, 10), slice(10, 20)),
        ("door", (30, 0, 40, 10)): (slice(0, 10), slice(30, 40)),
    }
    assert set(found) == set(expected)
    for key, (rows, cols) in expected.items():
        truth = np.zeros((H, W), bool)
        truth[rows, cols] = True
        np.testing.assert_array_equal(found[key][1], truth, err_msg=str(key))
    assert found[("ground", (0, 22, W, 40))][0] == pytest.approx(0.9)
    assert found[("ground", (0, 10, W, 22))][0] == pytest.approx(0.5)


def test_without_heights_or_for_stairs_the_touching_surfaces_stay_one_region() -> None:
    """Stairs are not level (their risers jump), so the same geometry labelled stairs is one staircase."""
    labels, depth = landing_scene()
    heights = pixel_heights(depth, UP, CAMERA)
    merged = class_regions(labels, probabilities(labels), CLASSES)
    assert sorted(CLASSES[c] for c in merged.labels) == ["door", "ground", "person"]
    stairs = np.where(labels == 1, 2, labels).astype(np.uint8)
    staircase = class_regions(stairs, probabilities(stairs), CLASSES, heights)
    assert sorted(CLASSES[c] for c in staircase.labels) == ["door", "person", "stairs"]
    assert staircase.masks[list(staircase.labels).index(1)].sum() == 30 * W


def test_the_floor_on_both_sides_of_a_staircase_is_one_instance_and_the_landing_another() -> None:
    labels, depth = landing_scene()
    labels[FLOOR_ROWS, 20:30] = 2  # a flight in front, cutting the floor in two
    regions = class_regions(labels, probabilities(labels), CLASSES, pixel_heights(depth, UP, CAMERA))
    ground = sorted((m for c, m in zip(regions.labels, regions.masks, strict=True) if c == 0), key=np.sum)
    assert len(ground) == 2
    floor = np.zeros((H, W), bool)
    floor[FLOOR_ROWS] = True
    floor[FLOOR_ROWS, 20:30] = False
    np.testing.assert_array_equal(ground[1], floor)
    assert ground[0][LANDING_ROWS].all() and ground[0].sum() == 12 * W


def test_a_piece_without_depth_stays_its_own_region() -> None:
    """A ground patch apart from the floor whose pixels are all cut (no depth) is neither lost nor given to the floor
    nearest to it."""
    labels, depth = landing_scene()
    labels[LANDING_ROWS] = 0
    labels[10:18, 5:45] = 1
    depth[10:18] = 0.0
    regions = class_regions(labels, probabilities(labels), CLASSES, pixel_heights(depth, UP, CAMERA))
    sizes = sorted(int(m.sum()) for c, m in zip(regions.labels, regions.masks, strict=True) if c == 0)
    assert sizes == [8 * 40, 18 * W]


def test_a_floor_between_two_objects_is_not_cut_by_their_heights() -> None:
    """Only jumps between two ground pixels split the ground: a door on either side of a two-row neck of a ramp
    (1 cm a column, so its two sides' medians differ by 30 cm) leaves it one instance."""
    labels = np.zeros((H, W), np.uint8)
    labels[FLOOR_ROWS] = 1
    labels[22:30, 20:30] = 4
    labels[32:40, 20:30] = 4
    heights = np.broadcast_to(-1.0 + 0.01 * np.arange(W), (H, W)).copy()
    heights[labels == 4] = 0.5
    regions = class_regions(labels, probabilities(labels), CLASSES, heights)
    assert [int(m.sum()) for c, m in zip(regions.labels, regions.masks, strict=True) if c == 0] == [18 * W - 160]


def test_a_cut_band_is_given_to_the_pieces_it_touches_not_across_a_gap() -> None:
    """A C-shaped ground region: its lower arm 0.5 m above the upper one (they meet through the left column) and
    without depth on its right part. The lower arm's depthless pixels go to the lower arm, which they touch, not to
    the upper arm straight above them across the background between the arms."""
    labels = np.zeros((H, W), np.uint8)
    labels[10:13, :] = 1
    labels[16:19, :] = 1
    labels[10:19, :3] = 1
    depth = plane_depth(slice(10, 16), -1.0) + plane_depth(slice(16, 19), -0.5)
    depth[10:19, :3] = plane_depth(slice(10, 19), -1.0)[10:19, :3]
    depth[16:19, 10:] = 0.0
    regions = class_regions(labels, probabilities(labels), CLASSES, pixel_heights(depth, UP, CAMERA), min_pixels=1)
    lower = [m for c, m in zip(regions.labels, regions.masks, strict=True) if c == 0 and m[17, 20]]
    assert len(lower) == 1 and lower[0][16:19, 3:].all() and not lower[0][10:13].any()


def test_at_most_100_regions_are_kept_the_best_scored_and_specks_below_64_pixels_dropped() -> None:
    """120 squares of 64 pixels scored 1/121 .. 120/121, the best one cut to 56 pixels: the next 100 are kept."""
    labels = np.zeros((100, 120), np.uint8)
    probability = np.zeros((100, 120))
    for i in range(120):
        rows, cols = slice(10 * (i // 12), 10 * (i // 12) + 8), slice(10 * (i % 12), 10 * (i % 12) + 8)
        labels[rows, cols] = 3
        probability[rows, cols] = (i + 1) / 121
    labels[90, 110:118] = 0
    regions = class_regions(labels, probabilities(labels, probability), CLASSES)
    assert len(regions) == 100 and (regions.masks.sum(axis=(1, 2)) == 64).all()
    np.testing.assert_allclose(regions.scores, np.arange(119, 19, -1) / 121, rtol=1e-6)
    for box, mask in zip(regions.boxes.astype(int), regions.masks, strict=True):
        assert mask[box[1] : box[3], box[0] : box[2]].all() and mask.sum() == (box[2] - box[0]) * (box[3] - box[1])


def test_heights_follow_the_direction_of_up_not_its_length() -> None:
    _, depth = landing_scene()
    np.testing.assert_allclose(pixel_heights(depth, 3 * UP, CAMERA), pixel_heights(depth, UP, CAMERA))
    assert pixel_heights(depth, np.zeros(3), CAMERA) is None
    assert pixel_heights(depth, np.array([np.nan, 1.0, 0.0]), CAMERA) is None


def test_depth_noise_does_not_split_a_level_floor_and_specks_are_left_out() -> None:
    labels, depth = landing_scene()
    depth = plane_depth(slice(10, 40), -1.0)
    depth *= 1 + 0.01 * np.random.default_rng(0).standard_normal(depth.shape)  # 1% depth noise: ~1-2 cm
    depth[:10] = 3.0
    labels[5:12, 45:48] = 2  # a 21-pixel speck of stairs
    regions = class_regions(labels, probabilities(labels), CLASSES, pixel_heights(depth, UP, CAMERA))
    assert sorted(CLASSES[c] for c in regions.labels) == ["door", "ground", "person"]


def test_class_probabilities_are_the_softmax_of_the_bilinearly_upsampled_logits() -> None:
    logits = torch.randn(5, 8, 10, generator=torch.Generator().manual_seed(0)) * 3
    up = functional.interpolate(logits[None], size=(H, W), mode="bilinear", align_corners=False)[0]
    reference = up.softmax(dim=0).permute(1, 2, 0).numpy()
    np.testing.assert_allclose(class_probabilities(logits, (H, W)), reference, atol=1e-5)


def test_a_person_the_head_is_unsure_of_is_a_candidate_scored_by_its_probability() -> None:
    """A person the head gives 0.3 (background 0.7, so the class image has no person) is one person instance, its
    exact mask, scored 0.3; the same for the ground is no instance (level classes offer no candidates unless named
    in candidate_classes), and none without candidates."""
    labels = np.zeros((H, W), np.uint8)
    p = probabilities(labels)
    p[5:25, 10:20, 0], p[5:25, 10:20, 3] = 0.7, 0.3
    regions = class_regions(labels, p, CLASSES)
    assert [CLASSES[c] for c in regions.labels] == ["person"] and regions.scores[0] == pytest.approx(0.3)
    truth = np.zeros((H, W), bool)
    truth[5:25, 10:20] = True
    np.testing.assert_array_equal(regions.masks[0], truth)
    np.testing.assert_array_equal(regions.boxes[0], [10, 5, 20, 25])
    assert len(class_regions(labels, p, CLASSES, candidate_probability=None)) == 0
    p[..., 1], p[..., 3] = p[..., 3], 0.0
    assert len(class_regions(labels, p, CLASSES)) == 0
    ground = class_regions(labels, p, CLASSES, candidate_classes=["ground"])  # asked for: the ground offers them
    assert [CLASSES[c] for c in ground.labels] == ["ground"] and ground.masks[0].sum() == 200
    p[..., 1], p[..., 0] = 0.0, 1.0 - CANDIDATE_PROBABILITY / 2
    p[5:25, 10:20, 4] = CANDIDATE_PROBABILITY / 2
    assert len(class_regions(labels, p, CLASSES)) == 0  # under the candidates' probability: nothing


def test_a_candidate_that_repeats_a_region_is_left_out_one_that_extends_it_is_kept() -> None:
    """A labelled door (10x10, probability 0.9) in a halo where the head gives the door 0.2 (background 0.8): a
    halo one pixel wide above and left of it makes the candidate the door again (IoU 100/121 > 0.7; kept at a
    duplicate IoU of 0.9), one five pixels wide all round (IoU 100/400) a second door instance, scored below the
    first by its mean probability."""
    labels = np.zeros((H, W), np.uint8)
    labels[10:20, 10:20] = 4
    p = probabilities(labels, 0.9)
    p[9:20, 9:20, 4] = np.where(labels[9:20, 9:20] == 4, 0.9, 0.2)  # one pixel above and left
    p[9:20, 9:20, 0] = 1 - p[9:20, 9:20, 4]
    regions = class_regions(labels, p, CLASSES)
    assert len(regions) == 1 and regions.masks[0].sum() == 100
    assert [int(m.sum()) for m in class_regions(labels, p, CLASSES, duplicate_iou=0.9).masks] == [100, 121]
    p[5:25, 5:25, 4] = np.where(labels[5:25, 5:25] == 4, 0.9, 0.2)
    p[5:25, 5:25, 0] = 1 - p[5:25, 5:25, 4]
    regions = class_regions(labels, p, CLASSES)
    assert [int(m.sum()) for m in regions.masks] == [100, 400]
    np.testing.assert_allclose(regions.scores, [0.9, (100 * 0.9 + 300 * 0.2) / 400], rtol=1e-6)


class _HeadOfTruth(torch.nn.Module):
    """A network whose dense head outputs the landing scene's true labels (logit 10 on the true class) at the image's
    resolution, and no instance candidates (post-processing is replaced)."""

    def __init__(self) -> None:
        super().__init__()
        cfg = load_model_config("yolact_res2net_lite")
        self.cfg = cfg.model_copy(update={"semantic_head": cfg.semantic_head.model_copy(update={"convs": 1})})
        labels, _ = landing_scene()
        self.logits = 10 * functional.one_hot(torch.from_numpy(labels).long(), 5).permute(2, 0, 1)[None].float()

    def forward(self, images: torch.Tensor, depth: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        return {"segm": self.logits}


def _landing_set(root: Path, with_depth: bool) -> CocoSegmentation:
    """The landing scene as a one-image COCO set: landing, floor, person and door annotated as rectangles, the
    record with the camera's up vector and pinhole, and (``with_depth``) its depth PNG."""
    _, depth = landing_scene()
    (root / "test").mkdir(parents=True)
    (root / "annotations").mkdir()
    Image.fromarray(np.full((H, W, 3), 120, np.uint8)).save(root / "test" / "a.png")
    if with_depth:
        (root / "depth" / "test").mkdir(parents=True)
        Image.fromarray(np.round(depth * 1000).astype(np.uint16)).save(root / "depth" / "test" / "a.png")
    boxes = [(1, 0, 10, W, 22), (1, 0, 22, W, 40), (3, 10, 0, 20, 10), (4, 30, 0, 40, 10)]
    anns = [
        {"id": i + 1, "image_id": 1, "category_id": c, "bbox": [x0, y0, x1 - x0, y1 - y0], "area": 1.0,
         "segmentation": [[x0, y0, x1, y0, x1, y1, x0, y1]]}
        for i, (c, x0, y0, x1, y1) in enumerate(boxes)
    ]  # fmt: skip
    record = {"id": 1, "file_name": "a.png", "height": H, "width": W, "up": UP.tolist()}
    record["pinhole"] = [CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy]
    coco = {"images": [record], "annotations": anns, "categories": [{"id": i + 1, "name": n} for i, n in
                                                                     enumerate(CLASSES)]}  # fmt: skip
    (root / "annotations" / "instances_test.json").write_text(json.dumps(coco))
    return CocoSegmentation(root, "test", CLASSES, 96)


def test_eval_scores_the_regions_of_a_true_class_image_perfectly_where_it_has_depth(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With depth and the camera's pose the regions are the four annotated instances (mask AP 1 for every class);
    without depth the landing and the floor are one ground region, which matches only the floor (IoU 0.6)."""
    none = Detections.none((H, W))
    monkeypatch.setattr(evaluation, "postprocess", lambda preds, sizes, *args, **kwargs: [none])
    metrics, _ = evaluation.evaluate(_HeadOfTruth(), _landing_set(tmp_path / "depth", True), depth_guide=0.0)
    assert metrics["regions"].map == pytest.approx(1.0)
    assert metrics["segm"].map == 0.0
    metrics, _ = evaluation.evaluate(_HeadOfTruth(), _landing_set(tmp_path / "flat", False), depth_guide=0.0)
    ground = metrics["regions"].per_class["ground"]
    assert 0.0 < ground["AP"] < 0.5 and metrics["regions"].per_class["person"]["AP"] == pytest.approx(1.0)


def test_a_candidate_is_compared_with_the_whole_region_and_not_with_a_speck() -> None:
    """A door region 10 wide and 30 tall of which only the top 10x12 has a door probability over the candidates'
    (the rest labelled door at 0.05: as guided labels or painted masks may be): the candidate, that part and a
    one-pixel halo above it (130 pixels), shares 120 of the region's 300 (IoU 0.39), so it is a second instance;
    and a 70-pixel candidate around a 50-pixel door speck (IoU 0.71 with it) is kept, the speck being no region."""
    labels = np.zeros((H, W), np.uint8)
    labels[5:35, 10:20] = 4
    p = probabilities(labels, 0.05)
    p[5:17, 10:20, 4], p[5:17, 10:20, 0] = 0.9, 0.1
    p[4, 10:20, 4], p[4, 10:20, 0] = 0.2, 0.8
    regions = class_regions(labels, p, CLASSES)
    assert sorted(int(m.sum()) for m in regions.masks) == [130, 300]
    labels[:] = 0
    labels[5:10, 30:40] = 4
    p = probabilities(labels, 0.9)
    p[3:5, 30:40, 4], p[3:5, 30:40, 0] = 0.2, 0.8
    regions = class_regions(labels, p, CLASSES)
    assert [int(m.sum()) for m in regions.masks] == [70]
