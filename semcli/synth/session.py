"""Write a synthetic D455 session (the session format of issue 2 §3) with exact ground truth."""

from __future__ import annotations

import io
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from semcli.geometry import RigidTransform
from semcli.session import topics
from semcli.session.images import depth_millimetres
from semcli.session.writer import SessionWriter
from semcli.synth.camera import COLOR_OFFSET, DEPTH_OFFSET, IMU_OFFSET, d455_intrinsics, link_to, make_trajectory
from semcli.synth.imu import RATE_HZ, ImuNoise, imu_samples
from semcli.synth.noise import DepthNoise, PoseError, perturbed, pose_errors
from semcli.synth.render import Raycaster
from semcli.synth.scene import Scene, make_scene
from semcli.synth.sensor import capture, raw_depth
from semcli.synth.truth import ground_truth_grid

START_NS = 1_700_000_000_000_000_000
"""Fixed first stamp (no wall clock, so the same seed gives the same bytes)."""


@dataclass(frozen=True)
class SessionSpec:
    """Everything that determines a synthetic session."""

    seed: int = 0
    frames: int = 60
    fps: float = 15.0
    scene: str = "stairs"
    mount: str = "handheld"
    width: int = 848
    height: int = 480
    riser: float = 0.15
    tread: float = 0.30
    steps: int = 8
    color_format: str = "jpeg"
    """"jpeg" (CompressedImage) or "raw" (rgb8 Image)."""
    jpeg_quality: int = 90
    grid_resolution: float = 0.02
    depth_stream: str = "aligned"
    """"aligned" (registered to color, as the RealSense ROS wrapper's aligned_depth_to_color) or "raw" (the left
    imager's own view on the depth topic, with its camera info; the map registers it). Raw depth has the disparity
    noise but not the dark / glossy holes, which are drawn on the color image."""
    depth_noise: DepthNoise = field(default_factory=DepthNoise)
    imu_noise: ImuNoise = field(default_factory=ImuNoise)
    pose_error: PoseError = field(default_factory=PoseError)
    """Error of the published /tf (the ground-truth topics and the IMU stay exact)."""


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    """Baseline JPEG bytes of an RGB image (deterministic for the same pixels)."""
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def session_rngs(seed: int) -> tuple[np.random.Generator, ...]:
    """The six independent streams of a session (scene, trajectory, depth noise, IMU, textures, pose error) from
    its seed; the pose-error stream is spawned after the others, so theirs are those of sessions before it."""
    seeds = np.random.SeedSequence(seed)
    first = [np.random.default_rng(s) for s in seeds.spawn(5)]
    return (*first, np.random.default_rng(seeds.spawn(1)[0]))


def write_session(path: Path, spec: SessionSpec) -> dict[str, object]:
    """Render ``spec.frames`` frames along an approach-and-climb trajectory and write them atomically.

    Returns a short summary (frames, duration, file size) for the command to print."""
    scene_rng, traj_rng, noise_rng, imu_rng, tex_rng, pose_rng = session_rngs(spec.seed)
    scene = make_scene(scene_rng, spec.scene, riser=spec.riser, tread=spec.tread, steps=spec.steps)
    duration = spec.frames / spec.fps
    trajectory = make_trajectory(traj_rng, scene.stairs, duration, spec.mount)
    about = json.dumps({k_: v for k_, v in asdict(trajectory).items() if k_ != "stairs"})
    return render_session(path, spec, scene, trajectory.pose, about, (noise_rng, imu_rng, tex_rng, pose_rng))


def render_session(
    path: Path,
    spec: SessionSpec,
    scene: Scene,
    pose_at: Callable[[float], RigidTransform],
    trajectory_json: str,
    rngs: tuple[np.random.Generator, np.random.Generator, np.random.Generator, np.random.Generator],
) -> dict[str, object]:
    """Render ``spec.frames`` frames of ``scene`` seen from T_map_link ``pose_at(t)`` and write the session
    atomically (``rngs``: depth noise, IMU, textures, pose error). The ray-casting scene is built once when nobody
    walks."""
    noise_rng, imu_rng, tex_rng, pose_rng = rngs
    duration = spec.frames / spec.fps
    k = d455_intrinsics(spec.width, spec.height)
    texture_seed = int(tex_rng.integers(0, 2**31))
    link_imu = link_to(IMU_OFFSET)
    imu = imu_samples(lambda t: pose_at(t).compose(link_imu), 0.0, duration, START_NS, spec.imu_noise, imu_rng)
    grid = ground_truth_grid(scene, spec.grid_resolution)
    metadata = {
        "device": {"name": "Intel RealSense D455 (simulated)", "serial_number": "synthetic", "usb_type": "none"},
        "synth": {
            "seed": str(spec.seed),
            "spec": json.dumps({k_: v for k_, v in asdict(spec).items() if not k_.endswith(("_noise", "_error"))}),
            "scene": json.dumps(scene.params),
            "trajectory": trajectory_json,
            "depth_noise": json.dumps(asdict(spec.depth_noise)),
            "imu_noise": json.dumps({**asdict(spec.imu_noise), "rate_hz": RATE_HZ}),
            **({"pose_error": json.dumps(asdict(spec.pose_error))} if spec.pose_error.enabled else {}),
        },
    }
    static_caster = None if scene.walkers else Raycaster(scene.mesh_at(0.0))
    aligned = spec.depth_stream != "raw"  # a raw stream is rendered from the depth camera, frame by frame
    with SessionWriter(path, metadata=metadata, atomic=True) as w:
        for child, offset in (
            (topics.COLOR_OPTICAL_FRAME, COLOR_OFFSET),
            (topics.DEPTH_OPTICAL_FRAME, DEPTH_OFFSET),
            (topics.IMU_OPTICAL_FRAME, IMU_OFFSET),
        ):
            w.write_tf(START_NS, topics.BASE_FRAME, child, link_to(offset), static=True)
        w.write_ground_truth_grid(START_NS, grid.height, grid.classes, grid.resolution, grid.origin_xy)
        imu_var = {"accel_var": spec.imu_noise.accel_sigma**2, "gyro_var": spec.imu_noise.gyro_sigma**2}
        imu_stamps = np.array([s.stamp_ns for s in imu], dtype=np.int64)
        written = 0
        errors = pose_errors(spec.pose_error, spec.frames, spec.fps, pose_rng) if spec.pose_error.enabled else None
        for i in range(spec.frames):
            t = i / spec.fps
            ns = START_NS + round(t * 1e9)
            upto = int(np.searchsorted(imu_stamps, ns, side="right")) if i < spec.frames - 1 else len(imu)
            for sample in imu[written:upto]:
                w.write_imu(sample, **imu_var)
            written = upto
            pose_link: RigidTransform = pose_at(t)
            caster = static_caster or Raycaster(scene.mesh_at(t))
            cap = capture(caster, scene, pose_link, k, spec.depth_noise, texture_seed, noise_rng, aligned_depth=aligned)
            published = pose_link if errors is None else perturbed(pose_link, errors[i])
            w.write_tf(ns, topics.MAP_FRAME, topics.BASE_FRAME, published)
            w.write_camera_info(topics.COLOR_INFO, ns, topics.COLOR_OPTICAL_FRAME, k)
            if spec.color_format == "jpeg":
                w.write_color_compressed(ns, encode_jpeg(cap.color, spec.jpeg_quality), "jpeg")
            else:
                w.write_color(ns, cap.color)
            if cap.depth is None:
                w.write_camera_info(topics.DEPTH_INFO, ns, topics.DEPTH_OPTICAL_FRAME, k)
                w.write_depth(
                    ns, depth_millimetres(raw_depth(caster, pose_link, k, spec.depth_noise, noise_rng)), aligned=False
                )
            else:
                w.write_camera_info(topics.ALIGNED_DEPTH_INFO, ns, topics.COLOR_OPTICAL_FRAME, k)
                w.write_depth(ns, depth_millimetres(cap.depth), aligned=True)
            w.write_ground_truth_frame(ns, cap.class_image, cap.instance_image)
    return {"frames": spec.frames, "duration_s": duration, "bytes": path.stat().st_size}
