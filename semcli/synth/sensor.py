"""One capture of the simulated D455: shaded color, noisy aligned depth and the exact labels of each pixel, or the
unregistered depth stream of the left imager."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semcli.geometry import CameraIntrinsics, RigidTransform
from semcli.synth.camera import BASELINE, COLOR_OFFSET, DEPTH_OFFSET, link_to
from semcli.synth.noise import DepthNoise, depth_holes, noisy_depth
from semcli.synth.render import Hits, Raycaster, shade
from semcli.synth.scene import Lighting, Material, Scene


@dataclass(frozen=True)
class Capture:
    """Images aligned to the color camera and its pose T_map_color."""

    color: np.ndarray
    depth: np.ndarray | None
    """(H, W) float32 measured depth (m), 0 where the D455 has none; None when not asked for (a session that
    records the raw depth stream renders it with raw_depth)."""
    exact_depth: np.ndarray
    """(H, W) float32 noise-free depth (m), 0 where no surface was hit."""
    class_image: np.ndarray
    instance_image: np.ndarray
    pose: RigidTransform


def color_view(
    caster: Raycaster,
    scene: Scene,
    pose_map_link: RigidTransform,
    k: CameraIntrinsics,
    texture_seed: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, Hits, RigidTransform]:
    """The shaded color image, the exact hits behind each pixel and the color camera pose T_map_color."""
    pose_color = pose_map_link.compose(link_to(COLOR_OFFSET))
    hits = caster.view(k, pose_color)
    return shade(caster, hits, scene.materials, scene.lighting, texture_seed, rng), hits, pose_color


def stereo_imagers(pose_map_link: RigidTransform) -> tuple[RigidTransform, RigidTransform]:
    """T_map_optical of the left imager (the depth optical frame) and of the right one, BASELINE to its right."""
    left = pose_map_link.compose(link_to(DEPTH_OFFSET))
    return left, pose_map_link.compose(link_to(DEPTH_OFFSET + np.array([0.0, -BASELINE, 0.0])))


def capture(
    caster: Raycaster,
    scene: Scene,
    pose_map_link: RigidTransform,
    k: CameraIntrinsics,
    noise: DepthNoise,
    texture_seed: int,
    rng: np.random.Generator,
    aligned_depth: bool = True,
) -> Capture:
    """Render the color view, then (``aligned_depth``) its measured depth: masked where either imager of the stereo
    pair cannot see the point, holes, disparity noise."""
    color, hits, pose_color = color_view(caster, scene, pose_map_link, k, texture_seed, rng)
    if not aligned_depth:
        return Capture(color, None, hits.depth, hits.class_image, hits.instance_image, pose_color)
    measurable = np.ones_like(hits.depth, dtype=bool)
    for imager in stereo_imagers(pose_map_link):
        measurable &= caster.seen_from(hits, imager.translation, k, imager)
    holes = None
    if noise.hole_dark_level > 0 or noise.hole_glossy_deg > 0:
        glossy = glossy_highlights(hits, scene.materials, scene.lighting, pose_color, noise.hole_glossy_deg)
        holes = depth_holes(color, glossy, noise, rng)
    depth = noisy_depth(hits.depth, measurable, noise, rng, holes)
    return Capture(color, depth, hits.depth, hits.class_image, hits.instance_image, pose_color)


def raw_depth(
    caster: Raycaster, pose_map_link: RigidTransform, k: CameraIntrinsics, noise: DepthNoise, rng: np.random.Generator
) -> np.ndarray:
    """The depth stream as a D455 records it unregistered (the depth optical frame, the left imager, intrinsics
    ``k``): the left imager's view, measured where the right imager sees the point too, with the disparity noise
    (no dark or glossy holes: those are modelled on the color image)."""
    left, right = stereo_imagers(pose_map_link)
    hits = caster.view(k, left)
    return noisy_depth(hits.depth, caster.seen_from(hits, right.translation, k, right), noise, rng)


def glossy_highlights(
    hits: Hits, materials: list[Material], light: Lighting, pose: RigidTransform, within_deg: float
) -> np.ndarray:
    """(H, W) bool: tiled (glossy) pixels whose mirror reflection of the light lies within ``within_deg`` of the
    ray back to the camera, where a real highlight saturates the imagers."""
    if within_deg <= 0:
        return np.zeros(hits.depth.shape, bool)
    glossy_kinds = np.array([m.kind == "tiles" for m in materials] + [False])
    glossy = glossy_kinds[hits.material]  # material -1 (no hit) reads the trailing False
    n, to_light = hits.normals, np.asarray(light.direction, float)
    n_dot_l = n @ to_light
    mirror = 2.0 * n_dot_l[..., None] * n - to_light
    view = np.asarray(pose.translation, float) - hits.points
    view /= np.maximum(np.linalg.norm(view, axis=-1, keepdims=True), 1e-9)
    return glossy & (n_dot_l > 0) & (np.einsum("ijk,ijk->ij", mirror, view) > np.cos(np.radians(within_deg)))
