"""Depth registered to the color image (what a RealSense's aligned_depth_to_color stream holds, up to the value
noted below), for frames recorded with raw depth: the segmenter reads depth in the color image's pixels (a
depth-aware head's input, the label guide).

Each measured depth pixel is back-projected with the depth intrinsics, moved by the depth-to-color extrinsics and
projected with the color intrinsics; its footprint (the bounding box of its four corners' projections) fills the
color pixels whose centres it covers, so a color image finer than the depth one gets no holes between projected
centres, and where footprints overlap the nearest surface is kept (a z-buffer: what the color camera sees). Color
pixels that no depth pixel reaches stay 0, unknown: the strip beside near objects that the depth camera sees behind
them (occlusion) and the color image's border outside the depth camera's view. The value is the depth along the
color optical axis (librealsense's align block, the same method otherwise, copies the depth camera's z).
Lens distortion is not modelled (semcli's camera model is the pinhole; the D4xx depth stream is rectified).
"""

from __future__ import annotations

import numpy as np

from semcli.frame import Frame
from semcli.geometry import CameraIntrinsics, RigidTransform
from semcli.pipeline.kernels import register_depth_kernel


def depth_in_color(
    depth: np.ndarray, depth_k: CameraIntrinsics, depth_to_color: RigidTransform, color_k: CameraIntrinsics
) -> np.ndarray:
    """(color height, width) float32 metres: ``depth`` ((H, W) metres along the depth camera's axis, 0 or nan
    unknown) seen from the color camera (module docstring); 0 where unknown."""
    out = np.zeros((color_k.height, color_k.width), np.float32)
    rotation = np.ascontiguousarray(depth_to_color.rotation, np.float64)
    translation = np.ascontiguousarray(depth_to_color.translation, np.float64)
    register_depth_kernel(
        np.ascontiguousarray(depth, np.float32), depth_k.pinhole, rotation, translation, color_k.pinhole, out
    )
    return out


def color_depth(frame: Frame) -> np.ndarray:
    """The frame's depth in the color image's pixels: as recorded when aligned, else registered."""
    if frame.aligned:
        return frame.depth
    return depth_in_color(frame.depth, frame.depth_intrinsics, frame.depth_to_color, frame.color_intrinsics)
