"""Stage 2: the semantic point cloud — depth pixels back-projected, moved into the color frame and labelled.

Back-projection with the depth intrinsics, X = (u−cx)Z/fx, Y = (v−cy)Z/fy, Z = d; the depth-to-color
extrinsics X' = R·X + b; the projection u' = K_color X' (rounded to the nearest pixel) picks the class pixel.
Aligned depth is registered to the color image already, so the class pixel is the depth pixel. Points with
invalid depth (0, nan, outside [min_depth, max_depth]) or that project outside the color image are dropped.

Mixed ("flying") pixels: at a depth edge a stereo matcher's window, like a lidar's footprint, straddles both
surfaces and reports a depth between them, a point floating in free space. A surface seen at incidence angle θ
changes depth by about z·s/(f·tan θ) between pixels s apart, so a pixel whose depth differs from a measured
4-neighbour's by more than that for θ = ``min_incidence_deg`` is dropped (as PCL's shadow-point filter does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semcli.atomic import write_atomically
from semcli.errors import InputError
from semcli.frame import Frame
from semcli.pipeline.kernels import cloud_kernel
from semcli.pipeline.workspace import Workspace


@dataclass(frozen=True)
class SemanticCloud:
    """Labelled 3D points of one frame."""

    points: np.ndarray
    """(N, 3) float32 in the color optical frame (semantic_cloud returns a column-major view)."""
    labels: np.ndarray
    """(N,) uint8 class ids (semcli.classes.SemanticClass) of the class-image pixel each point falls on."""
    depth_points: np.ndarray
    """(N, 3) float32 in the depth optical frame (the noise model's frame); the same array as ``points``
    when depth is aligned to color."""

    def __len__(self) -> int:
        return int(self.points.shape[0])


def semantic_cloud(
    frame: Frame,
    class_image: np.ndarray,
    *,
    stride: int = 1,
    min_depth: float = 0.1,
    max_depth: float = 10.0,
    min_incidence_deg: float = 0.0,
    workspace: Workspace | None = None,
) -> SemanticCloud:
    """Label every ``stride``-th depth pixel of ``frame`` with the class image (aligned to the color image).

    With a ``workspace`` the cloud's arrays are views into it (valid until its next frame) instead of new
    arrays. ``min_incidence_deg`` > 0 drops mixed pixels at depth edges (module docstring).
    """
    if stride < 1:
        raise InputError(f"cloud stride must be >= 1, got {stride}")
    kc = frame.color_intrinsics
    if class_image.shape != (kc.height, kc.width):
        h, w = class_image.shape[:2]
        raise InputError(f"class image is {w}x{h} but the color stream is {kc.width}x{kc.height}")
    depth = np.ascontiguousarray(frame.depth, np.float32)
    if frame.aligned and depth.shape != class_image.shape:
        raise InputError(
            f"aligned depth is {depth.shape[1]}x{depth.shape[0]} but the color stream is {kc.width}x{kc.height}"
        )
    kd = frame.depth_intrinsics
    ray_x = kd.ray_x(np.arange(0, depth.shape[1], stride)).astype(np.float32)  # X = ray_x[u]·Z
    ray_y = kd.ray_y(np.arange(0, depth.shape[0], stride)).astype(np.float32)  # Y = ray_y[v]·Z
    if stride > 1:  # the kernel walks every pixel it is given: hand it the sub-sampled images
        depth = np.ascontiguousarray(depth[::stride, ::stride])
        if frame.aligned:  # the class and color pixels are the depth pixels
            class_image = class_image[::stride, ::stride]
    capacity = depth.size
    ws = Workspace() if workspace is None else workspace
    points = ws.array("cloud.points", (3, capacity), np.float32)  # x, y, z rows: SIMD streams for the height kernel
    depth_points = points if frame.aligned else ws.array("cloud.depth_points", (3, capacity), np.float32)
    labels = ws.array("cloud.labels", (capacity,), np.uint8)
    n = cloud_kernel(
        depth,
        ray_x,
        ray_y,
        np.ascontiguousarray(frame.depth_to_color.rotation, np.float64),
        np.ascontiguousarray(frame.depth_to_color.translation, np.float64),
        kc.pinhole,
        np.ascontiguousarray(class_image, np.uint8),
        float(min_depth),
        float(max_depth),
        stride / (kd.fx * math.tan(math.radians(min_incidence_deg))) if min_incidence_deg > 0 else math.inf,
        frame.aligned,
        points[0],
        points[1],
        points[2],
        depth_points,
        labels,
        ws.array("cloud.keep", (depth.shape[1],), np.bool_),
    )
    pts = points[:, :n].T
    return SemanticCloud(pts, labels[:n], pts if frame.aligned else depth_points[:, :n].T)


def write_ply(path: Path, cloud: SemanticCloud, palette: np.ndarray | None = None) -> None:
    """Write the cloud as a binary little-endian PLY (x y z float, label uchar, red green blue uchar), atomically.

    RGB is ``palette[label]`` ((256, 3) uint8, the map's class colors), else grey.
    """
    n = len(cloud)
    rec = np.empty(
        n,
        dtype=[
            ("x", "<f4"),
            ("y", "<f4"),
            ("z", "<f4"),
            ("label", "u1"),
            ("red", "u1"),
            ("green", "u1"),
            ("blue", "u1"),
        ],
    )
    rec["x"], rec["y"], rec["z"] = cloud.points[:, 0], cloud.points[:, 1], cloud.points[:, 2]
    rec["label"] = cloud.labels
    rgb = np.asarray(palette, np.uint8)[cloud.labels] if palette is not None else np.full((n, 3), 128, np.uint8)
    rec["red"], rec["green"], rec["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment semcli semantic point cloud, color optical frame, metres\n"
        f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar label\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    write_atomically(Path(path), header.encode("ascii") + rec.tobytes())
