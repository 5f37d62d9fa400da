"""COCO-format instance segmentation data sets rendered from many random scenes (categories ground, stairs,
person, door), split by scene so that no scene appears in two splits.

The "wide" domain (default) randomises shape, material, light, camera platform and sensor so that colour alone
cannot tell the classes apart; "close" takes the wide domain's scenes from close beside a door or a staircase's
side, the views its test split's errors concentrate in; "basic" is the first generator (the shipped smoke-test
checkpoint's data)."""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image
from pycocotools import mask as mask_utils

from semcli.atomic import output_folder, write_atomically
from semcli.classes import SEGMENTATION_CLASSES, SemanticClass
from semcli.geometry import CameraIntrinsics, RigidTransform, rotation_zyx
from semcli.segmentation.layout import PINHOLE_FIELD, UP_FIELD, depth_file, depth_folder
from semcli.session.images import depth_millimetres
from semcli.synth.camera import COLOR_OFFSET, d455_intrinsics, link_to, make_trajectory
from semcli.synth.render import CameraResponse, Hits, Raycaster, shade
from semcli.synth.scene import Scene, make_scene, make_varied_scene, surface_height
from semcli.synth.sensor import color_view
from semcli.synth.session import encode_jpeg

SPLITS = ("train", "val", "test")
DOMAINS = ("wide", "close", "basic")
CATEGORIES = [{"id": i + 1, "name": n, "supercategory": "scene"} for i, n in enumerate(SEGMENTATION_CLASSES)]
PLATFORMS: dict[str, tuple[tuple[float, float], tuple[float, float], float]] = {
    "legged": ((0.35, 0.7), (5.0, 35.0), 3.0),
    "wheeled": ((0.3, 0.6), (-5.0, 25.0), 1.0),
    "handheld": ((1.0, 1.6), (15.0, 55.0), 5.0),
}
"""Camera height above the surface underneath (m), downward pitch range (deg) and roll sigma (deg)."""
VIEWS = {"below": 0.25, "climbing": 0.12, "top": 0.2, "descending": 0.1, "roam": 0.23, "person": 0.1}
"""Where wide-domain views are taken and how often: before the stairs looking up, on them going up, on the
landing looking down, on them going down, anywhere towards a landmark, near a person."""
CLOSE_VIEWS = {"door": 0.5, "flank": 0.5}
"""The close domain's views: 0.35-1.2 m in front of a door (closed, ajar or open), 0.25-1.0 m beside a
staircase's side, facing it: a door or a staircase's side filling the image looks like a wall."""
DOMAIN_VIEWS = {"wide": VIEWS, "close": CLOSE_VIEWS}


@dataclass(frozen=True)
class DatasetSpec:
    """Image counts per split (train, val, test), images per scene, image size and the seed."""

    seed: int = 0
    split: tuple[int, int, int] = (500, 150, 150)
    images_per_scene: int = 5
    width: int = 848
    height: int = 480
    jpeg_quality: int = 92
    """JPEG quality of the basic domain (the wide one draws 55-95 per image)."""
    min_area: int = 20
    """Instances with fewer visible pixels are not annotated."""
    domain: str = "wide"
    """"wide" (randomised shape, material, light, camera and sensor), "close" (its scenes, close to doors and
    staircase sides) or "basic" (the first generator)."""


def instance_annotations(class_image: np.ndarray, instance_image: np.ndarray, min_area: int) -> list[dict]:
    """COCO annotations (RLE mask, pixel-count area, bbox, iscrowd 0, the ray-cast ``instance_id``) for every
    visible instance of classes 1-4; one annotation per (instance, class) pair, without ids."""
    out = []
    for category in range(1, len(SEGMENTATION_CLASSES) + 1):
        in_class = class_image == category
        for inst in np.unique(instance_image[in_class]):
            mask = in_class & (instance_image == inst)
            area = int(mask.sum())
            if area < min_area:
                continue
            rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
            bbox = [float(v) for v in mask_utils.toBbox(rle)]
            rle_json = {"size": [int(s) for s in rle["size"]], "counts": rle["counts"].decode("ascii")}
            ann = {"category_id": category, "segmentation": rle_json, "area": area, "bbox": bbox, "iscrowd": 0}
            out.append({**ann, "instance_id": int(inst)})
    return out


def random_view(
    rng: np.random.Generator, pose: RigidTransform, landmarks: list[tuple[float, float, float]]
) -> RigidTransform:
    """A trajectory pose turned towards a random landmark (or a random direction) and jittered in pitch/roll."""
    forward = pose.rotation[:, 0]
    if landmarks and rng.random() < 0.7:
        target = np.asarray(landmarks[int(rng.integers(len(landmarks)))]) - pose.translation
        turn_angle = np.arctan2(target[1], target[0]) - np.arctan2(forward[1], forward[0]) + rng.normal(0.0, 0.15)
    else:
        turn_angle = rng.uniform(-0.9, 0.9)
    turn = rotation_zyx(float(turn_angle), 0.0, 0.0)
    tilt = rotation_zyx(0.0, float(rng.uniform(-0.25, 0.15)), float(rng.uniform(-0.05, 0.05)))
    return RigidTransform(turn @ pose.rotation @ tilt, pose.translation)


def _instance_centres(scene: Scene, cls: SemanticClass) -> list[np.ndarray]:
    """Mean vertex of each instance of a class in the static scene."""
    m = scene.static
    of_class = m.tri_class == cls
    return [
        m.vertices[m.triangles[of_class & (m.tri_instance == i)]].reshape(-1, 3).mean(axis=0)
        for i in np.unique(m.tri_instance[of_class])
    ]


def _door_spot(
    rng: np.random.Generator, scene: Scene, doors: list[np.ndarray]
) -> tuple[float, float, float, float] | None:
    """A spot 0.35-1.2 m in front of a random one of ``doors`` (centres), on the room side of its wall (the nearest
    one), facing it; None without doors."""
    if not doors:
        return None
    cx, cy, _ = doors[int(rng.integers(len(doors)))]
    x_min, x_max, y_min, y_max = scene.bounds
    inward = min(
        ((cx - x_min, (1.0, 0.0)), (x_max - cx, (-1.0, 0.0)), (cy - y_min, (0.0, 1.0)), (y_max - cy, (0.0, -1.0)))
    )[1]
    d, side = float(rng.uniform(0.35, 1.2)), float(rng.uniform(-0.4, 0.4))
    x = cx + d * inward[0] - side * inward[1]
    y = cy + d * inward[1] + side * inward[0]
    return x, y, float(np.arctan2(cy - y, cx - x) + rng.normal(0, 0.3)), 0.0


def _view_spot(
    rng: np.random.Generator, scene: Scene, mode: str, centres: dict[SemanticClass, list[np.ndarray]]
) -> tuple[float, float, float, float]:
    """(x, y, yaw, extra downward pitch in rad) of a view of the given kind (a door or person view in a scene
    without one is a roaming one); ``centres``: the scene's door and person centres."""
    st, (x_min, x_max, y_min, y_max) = scene.stairs, scene.bounds
    half = (y_max - y_min) / 2
    on_stairs_y = st.y + float(rng.uniform(-0.3, 0.3)) * st.width
    if mode == "below":
        x = float(rng.uniform(x_min + 0.4, max(st.x0 - 0.3, x_min + 0.5)))
        y = st.y + float(rng.uniform(-1, 1)) * min(1.2, half - 0.4)
        aim = float(rng.uniform(st.x0, st.x_top))
        return x, y, float(np.arctan2(st.y - y, aim - x) + rng.normal(0, 0.2)), 0.0
    if mode == "climbing":
        return float(rng.uniform(st.x0 - 0.1, st.x_top - 0.2)), on_stairs_y, float(rng.normal(0, 0.25)), 0.0
    if mode == "top":
        x = float(rng.uniform(st.x_top + 0.15, st.x_top + min(st.landing - 0.3, 1.5)))
        y = st.y + float(rng.uniform(-0.5, 0.5)) * (st.width + 0.6)
        return x, y, float(np.pi + rng.normal(0, 0.3)), float(np.radians(rng.uniform(5, 20)))
    if mode == "descending":
        x = float(rng.uniform(st.x0 + st.tread, st.x_top + 0.3))
        return x, on_stairs_y, float(np.pi + rng.normal(0, 0.25)), float(np.radians(rng.uniform(5, 15)))
    if mode == "flank":
        side = float(rng.choice([-1.0, 1.0]))
        y = st.y + side * (st.width / 2 + float(rng.uniform(0.25, 1.0)))
        return float(rng.uniform(st.x0, st.x_top)), y, float(-side * np.pi / 2 + rng.normal(0, 0.4)), 0.0
    spot = _door_spot(rng, scene, centres[SemanticClass.DOOR]) if mode == "door" else None
    if spot is not None:
        return spot
    people = centres[SemanticClass.PERSON] if mode == "person" else []
    if people:
        c = people[int(rng.integers(len(people)))]
        d, phi = float(rng.uniform(0.8, 3.5)), float(rng.uniform(-np.pi, np.pi))
        return c[0] + d * np.cos(phi), c[1] + d * np.sin(phi), float(phi + np.pi + rng.normal(0, 0.25)), 0.0
    x, y = float(rng.uniform(x_min + 0.3, x_max - 0.3)), float(rng.uniform(y_min + 0.3, y_max - 0.3))
    if scene.landmarks and rng.random() < 0.7:
        tx, ty, _ = scene.landmarks[int(rng.integers(len(scene.landmarks)))]
        return x, y, float(np.arctan2(ty - y, tx - x) + rng.normal(0, 0.2)), 0.0
    return x, y, float(rng.uniform(-np.pi, np.pi)), 0.0


def varied_view(
    rng: np.random.Generator, scene: Scene, caster: Raycaster, views: dict[str, float] = VIEWS
) -> tuple[RigidTransform, str, str]:
    """A wide-domain camera pose T_map_link with its view kind (drawn from ``views``' weights) and platform
    (legged, wheeled, hand-held): the platform's height above the surface underneath and its pitch and roll. Spots
    inside the room whose column holds anything above the walkable surface (clutter, a person, a railing) are
    drawn again (up to 20 tries; the last one is kept)."""
    platform = str(rng.choice(list(PLATFORMS)))
    (h_lo, h_hi), (p_lo, p_hi), roll_sd = PLATFORMS[platform]
    st, (x_min, x_max, y_min, y_max) = scene.stairs, scene.bounds
    modes, weights = list(views), np.array(list(views.values()))
    centres = {cls: _instance_centres(scene, cls) for cls in (SemanticClass.DOOR, SemanticClass.PERSON)}
    for _ in range(20):
        mode = str(rng.choice(modes, p=weights / weights.sum()))
        x, y, yaw, extra = _view_spot(rng, scene, mode, centres)
        if not (x_min + 0.25 < x < x_max - 0.25 and y_min + 0.25 < y < y_max - 0.25):
            continue
        ground = surface_height(st, x, y)
        t_hit, _ = caster.cast(np.array([[x, y, ground + 3.0]]), np.array([[0.0, 0.0, -1.0]]))
        if abs(t_hit[0] - 3.0) < 0.01:
            break
    pitch = np.radians(rng.uniform(p_lo, p_hi)) + extra
    roll = np.radians(rng.normal(0.0, roll_sd))
    pose = RigidTransform(
        rotation_zyx(yaw, float(pitch), float(roll)), np.array([x, y, ground + rng.uniform(h_lo, h_hi)])
    )
    return pose, mode, platform


def random_response(rng: np.random.Generator, width: int) -> CameraResponse:
    """Exposure, white balance, gamma, blur (half the images, scaled to the image width), vignetting and noise."""
    blur = float(rng.uniform(0.3, 1.6)) * width / 848 if rng.random() < 0.5 else 0.0
    return CameraResponse(
        exposure=float(np.clip(rng.lognormal(0.0, 0.35), 0.45, 2.2)),
        white_balance=tuple(float(v) for v in rng.uniform(0.85, 1.15, 3)),  # type: ignore[arg-type]
        gamma=float(rng.uniform(1.9, 2.5)),
        blur=blur,
        vignette=float(rng.uniform(0.0, 0.35)),
        noise=float(rng.uniform(0.5, 7.0)),
    )


def encode_png(image: np.ndarray) -> bytes:
    """Lossless PNG bytes of a mono8 or 16-bit label image."""
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.getvalue()


def _camera_fields(pose_color: RigidTransform, k: CameraIntrinsics) -> dict[str, list[float]]:
    """The image record's up vector and pinhole (layout.UP_FIELD, PINHOLE_FIELD) of a color camera at T_map_color."""
    return {UP_FIELD: [round(float(c), 6) for c in pose_color.up], PINHOLE_FIELD: [float(c) for c in k.pinhole]}


def _scene_views(
    rng: np.random.Generator, spec: DatasetSpec, k: CameraIntrinsics, n: int
) -> list[tuple[bytes, Hits, dict[str, object]]]:
    """``n`` views of one scene drawn from ``rng``: JPEG bytes, the exact hits behind the pixels, extra image
    record fields."""
    out = []
    if spec.domain == "basic":
        scene = make_scene(rng, "random")
        mount = str(rng.choice(["handheld", "robot"]))
        duration = float(rng.uniform(4.0, 12.0))
        trajectory = make_trajectory(rng, scene.stairs, duration, mount)
        texture_seed = int(rng.integers(0, 2**31))
        for _ in range(n):
            t = float(rng.uniform(0.0, duration))
            walkers = [(*w.placement(t)[:2], 1.2) for w in scene.walkers]
            pose = random_view(rng, trajectory.pose(t), scene.landmarks + walkers)
            color, hits, pose_color = color_view(Raycaster(scene.mesh_at(t)), scene, pose, k, texture_seed, rng)
            out.append((encode_jpeg(color, spec.jpeg_quality), hits, _camera_fields(pose_color, k)))
        return out
    scene = make_varied_scene(rng)
    caster = Raycaster(scene.static)
    texture_seed = int(rng.integers(0, 2**31))
    for _ in range(n):
        pose, mode, platform = varied_view(rng, scene, caster, DOMAIN_VIEWS[spec.domain])
        pose_color = pose.compose(link_to(COLOR_OFFSET))
        hits = caster.view(k, pose_color)
        color = shade(caster, hits, scene.materials, scene.lighting, texture_seed, rng, random_response(rng, k.width))
        extra = {
            "view": mode,
            "platform": platform,
            "camera_height": round(float(pose.translation[2]), 3),
            **_camera_fields(pose_color, k),
        }
        out.append((encode_jpeg(color, int(rng.integers(55, 96))), hits, extra))
    return out


def write_dataset(root: Path, spec: DatasetSpec) -> dict[str, int]:
    """Render the data set under ``root`` ({split}/*.jpg, annotations/instances_{split}.json, the exact class and
    instance images in labels/{split}/, the exact depth in depth/{split}/); returns the number of images per split.
    Scene ids are global and consecutive, so splits never share a scene."""
    k = d455_intrinsics(spec.width, spec.height)
    output_folder(root / "annotations")
    scene_id, counts = 0, {}
    for name, n_images in zip(SPLITS, spec.split, strict=True):
        output_folder(root / name)
        output_folder(root / "labels" / name)
        output_folder(depth_folder(root / name))
        images: list[dict] = []
        annotations: list[dict] = []
        while len(images) < n_images:
            rng = np.random.default_rng([spec.seed, scene_id])
            views = _scene_views(rng, spec, k, min(spec.images_per_scene, n_images - len(images)))
            for j, (jpeg, hits, extra) in enumerate(views):
                image_id = len(images) + 1
                stem = f"{scene_id:05d}_{j:02d}"
                write_atomically(root / name / f"{stem}.jpg", jpeg)
                write_atomically(root / "labels" / name / f"{stem}_class.png", encode_png(hits.class_image))
                write_atomically(root / "labels" / name / f"{stem}_instance.png", encode_png(hits.instance_image))
                write_atomically(depth_file(root / name, f"{stem}.jpg"), encode_png(depth_millimetres(hits.depth)))
                images.append(
                    {
                        "id": image_id,
                        "file_name": f"{stem}.jpg",
                        "width": k.width,
                        "height": k.height,
                        "scene_id": scene_id,
                        **extra,
                    }
                )
                for ann in instance_annotations(hits.class_image, hits.instance_image, spec.min_area):
                    annotations.append({"id": len(annotations) + 1, "image_id": image_id, **ann})
            scene_id += 1
        coco = {
            "info": {"description": f"semcli synthetic D455 data set, split {name}, seed {spec.seed}, {spec.domain}"},
            "licenses": [],
            "images": images,
            "annotations": annotations,
            "categories": CATEGORIES,
        }
        write_atomically(root / "annotations" / f"instances_{name}.json", json.dumps(coco).encode())
        counts[name] = len(images)
    return counts
