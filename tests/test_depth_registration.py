"""Depth registered to the color image (pipeline/register.py): against analytic geometry, the synthetic D455's ray
caster seen from the color camera, and librealsense's own align processing block on the real D435 recording."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from semcli.geometry import CameraIntrinsics, RigidTransform
from semcli.pipeline.register import color_depth, depth_in_color
from semcli.session.frames import Source
from semcli.synth.camera import COLOR_OFFSET, DEPTH_OFFSET, d455_intrinsics, link_to
from semcli.synth.render import Raycaster
from semcli.synth.scene import make_scene
from semcli.synth.session import session_rngs


def test_identical_cameras_give_the_depth_back() -> None:
    k = CameraIntrinsics(64, 48, 50.0, 52.0, 31.5, 23.5)
    depth = np.random.default_rng(0).uniform(0.5, 4.0, (48, 64)).astype(np.float32)
    depth[5, 7], depth[9, 9] = 0.0, np.nan
    out = depth_in_color(depth, k, RigidTransform.identity(), k)
    expected = np.nan_to_num(depth, nan=0.0)
    np.testing.assert_array_equal(out, expected)


@pytest.mark.parametrize("roll_deg", [0.0, 20.0, 45.0])
def test_a_rolled_color_camera_sees_a_wall_without_holes(roll_deg: float) -> None:
    """A wall 2 m ahead seen by a color camera rolled about the shared optical axis: every pixel whose ray meets
    the wall inside the depth camera's view is known, at 2 m (footprints are the corners' bounding boxes)."""
    k = CameraIntrinsics(40, 40, 40.0, 40.0, 19.5, 19.5)
    a = np.radians(roll_deg)
    roll = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    out = depth_in_color(np.full((40, 40), 2.0, np.float32), k, RigidTransform(roll, np.zeros(3)), k)
    centre = out[10:30, 10:30]
    np.testing.assert_allclose(centre, 2.0, rtol=1e-6)


def _patch_scene_depth(k: CameraIntrinsics, near: float, far: float, half: float) -> np.ndarray:
    """Depth image of a camera facing a wall at ``far`` with a square patch (|x|, |y| < half) at ``near``."""
    rays = k.pixel_rays()
    on_patch = (np.abs(rays[..., 0] * near) < half) & (np.abs(rays[..., 1] * near) < half)
    return np.where(on_patch, near, far).astype(np.float32)


def test_a_patch_before_a_wall_seen_from_a_finer_shifted_camera() -> None:
    """Depth camera 160x120, color camera 320x240 with another focal length, 15 cm to its left and 1 cm ahead (color
    frame = depth frame − t). Expected from the color camera's own rays: the patch where they meet it, the wall where
    they meet it unless the depth camera's view of that wall point is blocked by the patch (then unknown)."""
    kd = CameraIntrinsics(160, 120, 110.0, 110.0, 79.5, 59.5)
    kc = CameraIntrinsics(320, 240, 200.0, 200.0, 159.5, 119.5)
    t = np.array([0.15, 0.0, -0.01])  # p_color = p_depth + t: the color camera sits at −t in the depth frame
    near, far, half = 1.5, 3.0, 0.3
    out = depth_in_color(_patch_scene_depth(kd, near, far, half), kd, RigidTransform(np.eye(3), t), kc)

    rays = kc.pixel_rays()
    zc_near, zc_far = near + t[2], far + t[2]
    x_near, y_near = rays[..., 0] * zc_near - t[0], rays[..., 1] * zc_near - t[1]  # depth-frame x, y on the patch
    on_patch = (np.abs(x_near) < half) & (np.abs(y_near) < half)
    x_far, y_far = rays[..., 0] * zc_far - t[0], rays[..., 1] * zc_far - t[1]
    shadowed = (np.abs(x_far * near / far) < half) & (
        np.abs(y_far * near / far) < half
    )  # the depth ray meets the patch
    expected = np.where(on_patch, zc_near, np.where(shadowed, 0.0, zc_far))
    edges = ndimage.binary_dilation(ndimage.morphological_gradient(expected, size=3) > 0, iterations=2)
    u_far, v_far = kd.project(np.stack([x_far, y_far, np.full_like(x_far, far)], axis=-1))
    inside = (u_far > 2) & (u_far < kd.width - 3) & (v_far > 2) & (v_far < kd.height - 3) & ~edges  # wall in view
    np.testing.assert_allclose(out[inside], expected[inside], atol=1e-5)
    assert np.count_nonzero(shadowed & ~on_patch & inside) > 200  # the occlusion strip exists and stays unknown


def test_registered_raw_depth_matches_the_color_cameras_own_ray_cast() -> None:
    """The synthetic D455's depth stream (left imager) registered to the color camera 59 mm beside it against the
    exact depth the ray caster sees from the color camera (another computation: rays, not a forward projection)."""
    scene_rng, *_ = session_rngs(3)
    scene = make_scene(scene_rng, "stairs", riser=0.17, tread=0.28, steps=8)
    caster = Raycaster(scene.mesh_at(0.0))
    k = d455_intrinsics(424, 240)
    link = RigidTransform(np.eye(3), np.array([0.2, 0.1, 0.9])).compose(
        RigidTransform(
            np.array([[np.cos(0.5), 0, np.sin(0.5)], [0, 1, 0], [-np.sin(0.5), 0, np.cos(0.5)]]), np.zeros(3)
        )
    )
    depth_pose, color_pose = link.compose(link_to(DEPTH_OFFSET)), link.compose(link_to(COLOR_OFFSET))
    depth = caster.view(k, depth_pose).depth.astype(np.float32)
    truth = caster.view(k, color_pose).depth
    out = depth_in_color(depth, k, color_pose.inverse().compose(depth_pose), k)
    both = (out > 0) & (truth > 0)
    assert both.mean() > 0.95  # unknown: the occlusion strips and the image edge the depth camera does not see
    rel = np.abs(out - truth) / np.where(truth > 0, truth, 1.0)
    assert np.mean(rel[both] < 0.01) > 0.995
    # away from depth edges a pixel takes its own surface, off only by where in the footprint its centre lies
    jump = ndimage.maximum_filter(truth, 3) - ndimage.minimum_filter(truth, 3) > 0.02 * truth
    smooth = both & ~ndimage.binary_dilation(jump)
    assert smooth.mean() > 0.7
    assert rel[smooth].max() < 0.005
    assert np.median(rel[smooth]) < 0.001


def test_agrees_with_librealsense_align_on_the_real_d435_recording(realsense_bag: Path) -> None:
    """rs.align(color) on the recording's first frame set: the same known pixels but for its footprints, which reach
    a pixel farther (so it also fills the rims of holes), and the same depths where both know one. librealsense
    copies the depth camera's z into the color pixel; the comparison takes ours back to the depth frame."""
    rs = pytest.importorskip("pyrealsense2")
    cfg = rs.config()
    cfg.enable_device_from_file(str(realsense_bag), repeat_playback=False)
    pipe = rs.pipeline()
    profile = pipe.start(cfg)
    try:
        profile.get_device().as_playback().set_real_time(False)
        frames = pipe.wait_for_frames(5000)
        reference = rs.align(rs.stream.color).process(frames).get_depth_frame()
        raw = np.asanyarray(frames.get_depth_frame().get_data()).astype(np.float64)
        ref = np.asanyarray(reference.get_data()).astype(np.float64)
        scale = profile.get_device().first_depth_sensor().get_depth_scale()
    finally:
        pipe.stop()
    source = Source(realsense_bag)
    frame = next(f for f in source.frames() if np.allclose(f.depth, raw * scale, atol=1e-6))
    assert not frame.aligned
    ours = color_depth(frame)
    ref *= scale
    known, ref_known = ours > 0, ref > 0
    assert np.mean(known & ~ref_known) < 0.001
    assert np.mean(ref_known & ~known) < 0.05
    assert np.mean(ndimage.binary_dilation(known, iterations=2)[ref_known & ~known]) > 0.99
    k, ext = frame.color_intrinsics, frame.depth_to_color
    depth_z = ((k.back_project(ours) - ext.translation) @ ext.rotation)[..., 2]  # R^T (p − t): the depth frame's z
    both = known & ref_known
    diff = np.abs(depth_z[both] - ref[both])
    assert np.median(diff) < 0.0005
    assert np.mean(diff <= 0.001 + 0.005 * ref[both]) > 0.85
