"""The synthetic COCO data set loads in pycocotools, its masks are exactly the ray-cast instances, splits share
nothing, the same seed gives the same bytes; the wide domain's primitives against analytic ray casts."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from pycocotools.coco import COCO

from semcli.classes import SemanticClass
from semcli.synth.camera import COLOR_OFFSET, d455_intrinsics, link_to
from semcli.synth.dataset import DOMAIN_VIEWS, DatasetSpec, varied_view, write_dataset
from semcli.synth.mesh import LabelledMesh, box, merge
from semcli.synth.render import CameraResponse, Raycaster, shade
from semcli.synth.scene import (
    DOOR_THICKNESS,
    DOOR_WIDTH,
    DoorStyle,
    Person,
    StairsParams,
    StairStyle,
    _random_pose,
    body_mesh,
    door_mesh,
    make_varied_scene,
    staircase_mesh,
)

BASIC_DIGEST = "0542b9be7711594aee8c14e79885c9a4261411b61dafd6bb18255fc9f987c713"
SPEC = DatasetSpec(seed=5, split=(4, 2, 2), images_per_scene=2, width=160, height=90)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("coco")
    assert write_dataset(root, SPEC) == {"train": 4, "val": 2, "test": 2}
    return root


def _coco(root: Path, split: str) -> COCO:
    return COCO(str(root / "annotations" / f"instances_{split}.json"))


def test_loads_in_pycocotools_with_the_four_categories(dataset: Path) -> None:
    for split, n in zip(("train", "val", "test"), SPEC.split, strict=True):
        coco = _coco(dataset, split)
        assert {c["id"]: c["name"] for c in coco.loadCats(coco.getCatIds())} == {
            1: "ground",
            2: "stairs",
            3: "person",
            4: "door",
        }
        assert len(coco.getImgIds()) == n
        for img in coco.loadImgs(coco.getImgIds()):
            with Image.open(dataset / split / img["file_name"]) as im:
                assert im.format == "JPEG" and im.size == (img["width"], img["height"])


def test_decoded_mask_areas_and_boxes_match_the_annotations(dataset: Path) -> None:
    coco = _coco(dataset, "train")
    anns = coco.loadAnns(coco.getAnnIds())
    assert {a["category_id"] for a in anns} >= {1, 2}
    for ann in anns:
        mask = coco.annToMask(ann)
        assert mask.shape == (SPEC.height, SPEC.width)
        assert int(mask.sum()) == ann["area"]
        rows, cols = np.nonzero(mask)
        x, y, w, h = ann["bbox"]
        assert (x, y, w, h) == (cols.min(), rows.min(), cols.max() - cols.min() + 1, rows.max() - rows.min() + 1)
        assert ann["iscrowd"] == 0


def test_instances_of_one_image_do_not_overlap(dataset: Path) -> None:
    coco = _coco(dataset, "val")
    for img_id in coco.getImgIds():
        total = sum(coco.annToMask(a).astype(int) for a in coco.loadAnns(coco.getAnnIds(imgIds=[img_id])))
        assert np.max(total) <= 1


def test_splits_share_no_image_and_no_scene(dataset: Path) -> None:
    scenes, digests = {}, {}
    for split in ("train", "val", "test"):
        imgs = _coco(dataset, split).dataset["images"]
        scenes[split] = {i["scene_id"] for i in imgs}
        digests[split] = {hashlib.sha256((dataset / split / i["file_name"]).read_bytes()).hexdigest() for i in imgs}
    assert not scenes["train"] & scenes["val"] and not scenes["train"] & scenes["test"]
    assert not scenes["val"] & scenes["test"]
    assert len(scenes["train"]) == 2
    all_digests = [d for s in digests.values() for d in s]
    assert len(set(all_digests)) == sum(SPEC.split)


def test_same_seed_same_files(dataset: Path, tmp_path: Path) -> None:
    spec = DatasetSpec(seed=5, split=(2, 0, 0), images_per_scene=2, width=160, height=90)
    write_dataset(tmp_path, spec)
    for name in ("00000_00.jpg", "00000_01.jpg", "00000_01_class.png", "00000_01_instance.png", "00000_01.png"):
        folder = "train" if name.endswith(".jpg") else "labels/train" if "_" in name[6:] else "depth/train"
        assert (tmp_path / folder / name).read_bytes() == (dataset / folder / name).read_bytes()


def test_depth_beside_each_image_is_16_bit_millimetres_behind_every_labelled_pixel(dataset: Path) -> None:
    """depth/{split}/{stem}.png: uint16 mm at the image's size, a surface (1 cm to 30 m away) behind every labelled
    pixel."""
    for split in ("train", "val", "test"):
        coco = _coco(dataset, split)
        for img in coco.loadImgs(coco.getImgIds()):
            stem = img["file_name"].removesuffix(".jpg")
            with Image.open(dataset / "depth" / split / f"{stem}.png") as d:
                depth = np.array(d)
            cls, _ = _labels(dataset, split, img["file_name"])
            assert depth.dtype == np.uint16 and depth.shape == (img["height"], img["width"])
            assert np.all((depth[cls > 0] >= 10) & (depth[cls > 0] <= 30000))


def test_basic_domain_is_the_first_generator(tmp_path: Path) -> None:
    """Pinned digest of the image the first generator (before the wide domain, commit d51fb44) rendered."""
    write_dataset(tmp_path, DatasetSpec(seed=5, split=(1, 0, 0), width=160, height=90, domain="basic"))
    digest = hashlib.sha256((tmp_path / "train" / "00000_00.jpg").read_bytes()).hexdigest()
    assert digest == BASIC_DIGEST


def _labels(root: Path, split: str, file_name: str) -> tuple[np.ndarray, np.ndarray]:
    stem = file_name.removesuffix(".jpg")
    with (
        Image.open(root / "labels" / split / f"{stem}_class.png") as c,
        Image.open(root / "labels" / split / f"{stem}_instance.png") as i,
    ):
        return np.array(c), np.array(i)


def test_masks_are_exactly_the_ray_cast_instances(dataset: Path) -> None:
    """Every (class, instance) region of the ray-cast label images with enough pixels is one annotation whose
    decoded mask is exactly that region; nothing else is annotated."""
    for split in ("train", "val", "test"):
        coco = _coco(dataset, split)
        for img in coco.loadImgs(coco.getImgIds()):
            cls, inst = _labels(dataset, split, img["file_name"])
            assert cls.shape == inst.shape == (img["height"], img["width"]) and inst.dtype == np.uint16
            expected = {}
            for c in range(1, 5):
                ids, counts = np.unique(inst[cls == c], return_counts=True)
                expected |= {(c, int(i)): int(n) for i, n in zip(ids, counts, strict=True) if n >= SPEC.min_area}
            anns = coco.loadAnns(coco.getAnnIds(imgIds=[img["id"]]))
            assert {(a["category_id"], a["instance_id"]): a["area"] for a in anns} == expected
            for a in anns:
                region = (cls == a["category_id"]) & (inst == a["instance_id"])
                np.testing.assert_array_equal(coco.annToMask(a).astype(bool), region)


def _first_hit(mesh: LabelledMesh, origin: list[float], direction: list[float]) -> tuple[float, int]:
    t, prim = Raycaster(mesh).cast(np.array([origin], float), np.array([direction], float))
    return float(t[0]), int(mesh.tri_class[prim[0]]) if np.isfinite(t[0]) else -1


STAIRS = StairsParams(x0=1.0, y=0.0, width=1.0, riser=0.16, tread=0.28, steps=5, landing=1.0)


def _stairs_and_landing(style: StairStyle) -> LabelledMesh:
    top = STAIRS.steps * STAIRS.riser
    landing = box(np.array([STAIRS.x_top, -2.0, 0.0]), np.array([STAIRS.x_top + 1.0, 2.0, top]), 0, 9, 0)
    return merge([*staircase_mesh(STAIRS, style, 0, 1, (2, 0)), landing])


@pytest.mark.parametrize("open_risers", [False, True])
def test_open_risers_let_a_ray_under_the_treads_through(open_risers: bool) -> None:
    mesh = _stairs_and_landing(StairStyle(open_risers=open_risers))
    t, cls = _first_hit(mesh, [0.0, 0.0, STAIRS.riser / 2], [1.0, 0.0, 0.0])
    if open_risers:  # under every floating tread, onto the landing's front face
        assert (t, cls) == (pytest.approx(STAIRS.x_top, abs=1e-4), SemanticClass.BACKGROUND)
    else:
        assert (t, cls) == (pytest.approx(STAIRS.x0, abs=1e-4), SemanticClass.STAIRS)


@pytest.mark.parametrize("open_risers", [False, True])
def test_a_nosing_overhangs_the_riser_below(open_risers: bool) -> None:
    nosing, k = 0.03, 3
    front = STAIRS.x0 + (k - 1) * STAIRS.tread
    for style, tread_below in ((StairStyle(open_risers, nosing), k), (StairStyle(open_risers, 0.0), k - 1)):
        t, cls = _first_hit(_stairs_and_landing(style), [front - nosing / 2, 0.0, 3.0], [0.0, 0.0, -1.0])
        assert cls == SemanticClass.STAIRS and 3.0 - t == pytest.approx(tread_below * STAIRS.riser, abs=1e-4)


def test_railings_are_obstacles_above_the_treads() -> None:
    mesh = _stairs_and_landing(StairStyle(railings=(True, False)))
    x = STAIRS.x0 + 0.5 * STAIRS.tread  # the first post
    t, cls = _first_hit(mesh, [x, -STAIRS.width / 2 + 0.03, 3.0], [0.0, 0.0, -1.0])
    assert cls == SemanticClass.BACKGROUND and 3.0 - t == pytest.approx(STAIRS.riser + 0.9 + 0.05, abs=1e-3)


def test_doors_closed_block_the_opening_and_open_ones_stand_at_the_hinge() -> None:
    wall_t = 0.1
    closed = merge(door_mesh(DoorStyle(angle=0.0, frame=True, handle=True), wall_t, (1, 2), (0, 0, 0)))
    t, cls = _first_hit(closed, [0.0, -1.0, 1.5], [0.0, 1.0, 0.0])
    assert cls == SemanticClass.DOOR and t == pytest.approx(1.0 + wall_t / 2 - DOOR_THICKNESS / 2, abs=1e-4)
    t, cls = _first_hit(closed, [-DOOR_WIDTH / 2 - 0.035, -1.0, 1.0], [0.0, 1.0, 0.0])
    assert cls == SemanticClass.BACKGROUND and t == pytest.approx(0.98, abs=1e-4)  # the frame, 2 cm proud
    opened = merge(door_mesh(DoorStyle(angle=np.pi / 2, hinge=1.0), wall_t, (1, 2), (0, 0, 0)))
    assert _first_hit(opened, [0.0, -1.0, 1.5], [0.0, 1.0, 0.0])[1] == -1  # the opening is free
    t, cls = _first_hit(opened, [-1.0, -0.4, 1.5], [1.0, 0.0, 0.0])  # the panel swung into the room
    assert cls == SemanticClass.DOOR and t == pytest.approx(1.0 + DOOR_WIDTH / 2 - DOOR_THICKNESS / 2, abs=1e-4)


def test_posed_people_stand_on_their_surface() -> None:
    rng = np.random.default_rng(3)
    for i in range(40):
        pose = _random_pose(rng)
        if i % 2:  # a held step with the legs at different angles: the lower foot carries the body
            pose["legs"] = tuple(float(a) for a in rng.uniform(-0.5, 0.5, 2))
        z = float(rng.choice([0.0, 0.48]))
        p = Person(
            7,
            float(rng.uniform(1.0, 1.95)),
            0.5,
            -0.2,
            float(rng.uniform(-3, 3)),
            z=z,
            legs=pose["legs"],
            arms=pose["arms"],
            spread=pose["spread"],
            lean=pose["lean"],
        )
        v = body_mesh(p, 0.0).vertices
        assert v[:, 2].min() == pytest.approx(z, abs=1e-9)
        assert v[:, 2].max() <= z + p.height + 0.65 * p.height / 1.75  # a raised arm reaches above the head


def test_varied_scenes_often_build_the_stairs_from_the_floor_material() -> None:
    same = 0
    for seed in range(16):
        m = make_varied_scene(np.random.default_rng([9, seed])).static
        floor = m.tri_material[(m.tri_class == SemanticClass.GROUND)][0]  # the floor comes first
        same += bool(np.all(m.tri_material[m.tri_class == SemanticClass.STAIRS] == floor))
    assert 3 <= same <= 13


def test_views_are_taken_from_platform_heights_above_the_real_surface() -> None:
    """The camera's height over whatever is under it (ray cast, not the analytic stairs) is 0.3-1.6 m; some views
    look down the staircase from above its top."""
    scene = make_varied_scene(np.random.default_rng([2, 0]))
    caster = Raycaster(scene.static)
    rng = np.random.default_rng(1)
    modes = set()
    top = scene.stairs.steps * scene.stairs.riser
    for _ in range(40):
        pose, mode, _ = varied_view(rng, scene, caster)
        t, _ = caster.cast(pose.translation[None], np.array([[0.0, 0.0, -1.0]]))
        assert 0.3 - 1e-6 <= t[0] <= 1.6 + 1e-6
        if mode == "top":
            assert pose.translation[2] > top + 0.3 and pose.rotation[0, 0] < 0  # above the top, facing down the stairs
        modes.add(mode)
    assert {"below", "top", "climbing", "descending"} <= modes


def test_camera_response_exposure_brightens_and_blur_smooths() -> None:
    scene = make_varied_scene(np.random.default_rng([2, 1]))
    caster = Raycaster(scene.static)
    pose, _, _ = varied_view(np.random.default_rng(0), scene, caster)
    k = d455_intrinsics(160, 90)
    hits = caster.view(k, pose.compose(link_to(COLOR_OFFSET)))

    def render(**kw: float) -> np.ndarray:
        response = CameraResponse(noise=0.0, **kw)  # type: ignore[arg-type]
        return shade(caster, hits, scene.materials, scene.lighting, 0, np.random.default_rng(0), response).astype(float)

    plain, bright, soft = render(), render(exposure=2.0), render(blur=2.0)
    assert bright.mean() > plain.mean() + 5
    assert np.abs(np.diff(soft, axis=1)).mean() < 0.7 * np.abs(np.diff(plain, axis=1)).mean()


def test_close_views_see_a_near_door_or_the_staircase_side() -> None:
    """The close domain's door views see a door within 1.6 m, its flank views the staircase; the wide domain's
    views of the same scenes see doors far less (ray-cast class images)."""
    k = d455_intrinsics(106, 60)
    rng = np.random.default_rng(3)
    target = {"door": SemanticClass.DOOR, "flank": SemanticClass.STAIRS}
    share: dict[str, list[float]] = {"door": [], "flank": [], "wide door": []}
    door_depth = []
    for seed in range(3):
        scene = make_varied_scene(np.random.default_rng([4, seed]))
        caster = Raycaster(scene.static)
        for _ in range(8):
            pose, mode, _ = varied_view(rng, scene, caster, DOMAIN_VIEWS["close"])
            hits = caster.view(k, pose.compose(link_to(COLOR_OFFSET)))
            seen = hits.class_image == target[mode]
            share[mode].append(float(seen.mean()))
            if mode == "door" and seen.any():
                door_depth.append(float(np.median(hits.depth[seen])))
            pose, _, _ = varied_view(rng, scene, caster, DOMAIN_VIEWS["wide"])
            hits = caster.view(k, pose.compose(link_to(COLOR_OFFSET)))
            share["wide door"].append(float((hits.class_image == SemanticClass.DOOR).mean()))
    assert min(len(v) for v in share.values()) >= 6
    assert np.median(share["door"]) > 0.1 and np.median(share["flank"]) > 0.25
    assert np.mean(share["door"]) > 10 * np.mean(share["wide door"])
    assert np.median(door_depth) < 1.6
