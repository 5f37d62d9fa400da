"""Synthetic ground truth against analytic geometry and an independent (Möller–Trumbore) ray caster."""

from __future__ import annotations

import numpy as np
import pytest

from semcli.classes import SemanticClass
from semcli.geometry import RigidTransform, rotation_zyx
from semcli.synth.camera import COLOR_OFFSET, d455_intrinsics, link_to
from semcli.synth.mesh import box, merge
from semcli.synth.noise import DepthNoise
from semcli.synth.render import Raycaster
from semcli.synth.scene import Lighting, Material, Scene, StairsParams, make_scene
from semcli.synth.sensor import capture
from semcli.synth.truth import ground_truth_grid

K = d455_intrinsics(212, 120)


@pytest.fixture(scope="module")
def scene() -> Scene:
    return make_scene(np.random.default_rng(7), "stairs")


def _view(scene: Scene, pose_link: RigidTransform):
    pose_color = pose_link.compose(link_to(COLOR_OFFSET))
    return Raycaster(scene.mesh_at(0.0)).view(K, pose_color), pose_color


def _pixel_rays(pose_color: RigidTransform) -> np.ndarray:
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    d = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(u.shape)], axis=-1)
    return d @ pose_color.rotation.T


def test_d455_intrinsics_have_87_degree_hfov() -> None:
    k = d455_intrinsics()
    assert (k.width, k.height) == (848, 480)
    assert np.degrees(2 * np.arctan(k.width / 2 / k.fx)) == pytest.approx(87.0)
    assert k.fx == pytest.approx(446.8, abs=0.1)


def test_floor_depth_matches_camera_height_and_ray_angle(scene: Scene) -> None:
    pose_link = RigidTransform(rotation_zyx(0.1, np.radians(40), 0.02), np.array([-1.0, 0.0, 1.3]))
    hits, pose_color = _view(scene, pose_link)
    rays = _pixel_rays(pose_color)
    floor = (hits.class_image == SemanticClass.GROUND) & (hits.points[..., 2] < 0.01)
    assert floor.mean() > 0.3
    h = pose_color.translation[2]
    # the unnormalised pixel ray has z = 1 in the camera, so the hit parameter is the optical-axis depth
    expected = h / -rays[..., 2]
    np.testing.assert_allclose(hits.depth[floor], expected[floor], rtol=1e-5)


def test_stair_tread_points_lie_at_multiples_of_the_riser(scene: Scene) -> None:
    st = scene.stairs
    pose_link = RigidTransform(rotation_zyx(0.0, np.radians(35), 0.0), np.array([st.x0 - 1.2, 0.05, 1.4]))
    hits, pose_color = _view(scene, pose_link)
    d = hits.depth
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    cam = np.stack([(u - K.cx) / K.fx * d, (v - K.cy) / K.fy * d, d], axis=-1)
    pts = pose_color.apply(cam.reshape(-1, 3)).reshape(cam.shape)
    tread = (hits.class_image == SemanticClass.STAIRS) & (np.abs(hits.normals[..., 2]) > 0.99)
    assert tread.sum() > 200
    z = pts[tread][:, 2]
    steps = np.rint(z / 0.15)
    np.testing.assert_allclose(z, steps * 0.15, atol=2e-4)
    assert set(np.unique(steps).astype(int)) >= {1, 2, 3}
    # each tread spans one 30 cm stretch in x after the first riser at x0
    x = pts[tread][:, 0]
    assert np.all((x >= st.x0 + (steps - 1) * 0.30 - 1e-3) & (x <= st.x0 + steps * 0.30 + 1e-3))


def _moller_trumbore(origin: np.ndarray, direction: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Ray parameter of the hit with each triangle (inf where missed)."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - tri[:, 0]
    a = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    b = (q @ direction) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (a >= 0) & (b >= 0) & (a + b <= 1) & (t > 1e-9)
    return np.where(hit, t, np.inf)


def test_class_and_instance_images_agree_with_the_mesh_each_ray_hits(scene: Scene) -> None:
    pose_link = RigidTransform(rotation_zyx(0.6, np.radians(30), 0.0), np.array([0.0, -0.5, 1.2]))
    mesh = scene.mesh_at(0.0)
    hits, pose_color = _view(scene, pose_link)
    rays = _pixel_rays(pose_color)
    tri = mesh.vertices[mesh.triangles]
    rng = np.random.default_rng(0)
    seen = set()
    for v, u in zip(rng.integers(0, K.height, 60), rng.integers(0, K.width, 60), strict=True):
        t = _moller_trumbore(pose_color.translation, rays[v, u], tri)
        best = int(np.argmin(t))
        if not np.isfinite(t[best]):
            assert hits.depth[v, u] == 0 and hits.class_image[v, u] == 0
            continue
        if np.sort(t)[1] - t[best] < 1e-4:  # an edge shared by two triangles of different labels: ambiguous
            continue
        assert hits.depth[v, u] == pytest.approx(t[best], rel=1e-4)
        assert hits.class_image[v, u] == mesh.tri_class[best]
        assert hits.instance_image[v, u] == mesh.tri_instance[best]
        seen.add(int(mesh.tri_class[best]))
    assert {int(SemanticClass.GROUND), int(SemanticClass.BACKGROUND)} <= seen


def test_stereo_shadow_next_to_an_occluder_is_invalid() -> None:
    """A wall 3 m ahead behind a 20 cm wide post 1 m ahead: wall pixels whose point either imager cannot see
    (the segment to the left imager at the link origin or the right one 95 mm to its right crosses the post, or
    the point is outside that imager's view) have no depth; all other wall pixels do."""
    bg = int(SemanticClass.BACKGROUND)
    wall = box(np.array([3.0, -5, -5]), np.array([3.1, 5, 5]), bg, 1, 0)
    post = box(np.array([1.0, -0.1, -5]), np.array([1.05, 0.1, 5]), bg, 2, 0)
    scene = Scene(
        StairsParams(),
        (-1, 4, -5, 5),
        merge([wall, post]),
        [],
        [Material("paint", (0.5, 0.5, 0.5), 1.0)],
        Lighting((0.0, 0.0, 1.0), 0.5, 0.5, (1.0, 1.0, 1.0)),
    )
    cap = capture(
        Raycaster(scene.static), scene, RigidTransform.identity(), K, DepthNoise(), 0, np.random.default_rng(0)
    )
    rays = _pixel_rays(cap.pose)
    row = K.height // 2
    on_wall = cap.exact_depth[row] > 2.5
    pts = cap.pose.translation + cap.exact_depth[row, :, None] * rays[row]
    blocked = np.zeros(K.width, bool)
    for imager_y in (0.0, -0.095):
        # the segment crosses the post's front plane x = 1.0 at y = imager_y + (y_p - imager_y) * 1.0 / x_p
        y_cross = imager_y + (pts[:, 1] - imager_y) * 1.0 / pts[:, 0]
        blocked |= np.abs(y_cross) < 0.1
        u = K.fx * -(pts[:, 1] - imager_y) / pts[:, 0] + K.cx
        blocked |= (u < -0.5) | (u > K.width - 0.5)
    assert np.any(on_wall & blocked)
    assert np.all(cap.depth[row][on_wall & blocked] == 0)
    assert np.all(cap.depth[row][on_wall & ~blocked] > 0)
    color_only = capture(
        Raycaster(scene.static), scene, RigidTransform.identity(), K, DepthNoise(), 0, np.random.default_rng(0),
        aligned_depth=False,
    )  # fmt: skip
    assert color_only.depth is None  # a raw-depth session's frames: no aligned depth made, the same color and labels
    np.testing.assert_array_equal(color_only.color, cap.color)
    np.testing.assert_array_equal(color_only.class_image, cap.class_image)


def test_walkers_move_at_their_speed_and_the_rest_stays_put(scene: Scene) -> None:
    (walker,) = scene.walkers
    a, b = scene.mesh_at(0.0), scene.mesh_at(0.5)
    person = (a.tri_class == SemanticClass.PERSON) & (a.tri_instance == walker.instance)
    va, vb = a.vertices[a.triangles[person]], b.vertices[b.triangles[person]]
    # the body's mean x advances by speed * t (walking along +x at first), y and the feet stay at floor level
    assert vb[..., 0].mean() - va[..., 0].mean() == pytest.approx(walker.speed * 0.5, abs=0.03)
    assert vb[..., 2].min() == pytest.approx(0.0, abs=0.03)
    np.testing.assert_array_equal(a.vertices[a.triangles[~person]], b.vertices[b.triangles[~person]])


def test_ground_truth_grid_has_the_plank_as_a_2_5_cm_obstacle(scene: Scene) -> None:
    grid = ground_truth_grid(scene, 0.02)
    plank = (grid.classes == SemanticClass.OBSTACLE) & (np.abs(grid.height - 0.025) < 1e-4)
    assert plank.sum() * 0.02**2 == pytest.approx(float(scene.params["plank_length"]) * 0.2, rel=0.1)
