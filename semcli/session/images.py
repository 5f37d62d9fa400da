"""Pixels of recorded image messages: color as RGB uint8, depth as float32 metres (0 where invalid).

Raw sensor_msgs/Image goes through :func:`semcli.session.messages.image_array`; CompressedImage color is
JPEG/PNG (Pillow); CompressedImage depth is compressed_depth_image_transport's "compressedDepth png":
a 12-byte config header followed by a 16-bit PNG of the raw depth units.
"""

from __future__ import annotations

from io import BytesIO
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError

from semcli.errors import InputError
from semcli.session import messages as m

COLOR_ENCODINGS = ("rgb8", "bgr8")
DEPTH_UNIT_ENCODINGS = ("16UC1", "mono16")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def is_compressed(msg: Any) -> bool:
    """True for sensor_msgs/CompressedImage (it has ``format`` instead of ``encoding``)."""
    return hasattr(msg, "format")


def image_size(msg: Any, label: str) -> tuple[int, int]:
    """(width, height) of an image message (a compressed one is decoded to find out)."""
    if not is_compressed(msg):
        return int(msg.width), int(msg.height)
    return _open(msg, label).size


def _open(msg: Any, label: str) -> Image.Image:
    data = bytes(np.asarray(msg.data, np.uint8))
    if "compresseddepth" in str(msg.format).lower():
        start = data.find(PNG_SIGNATURE, 0, 64)
        if start < 0:
            raise InputError(f"{label}: unsupported compressed depth format {msg.format!r} (expected png)")
        data = data[start:]
    try:
        img = Image.open(BytesIO(data))
        img.load()
    except (UnidentifiedImageError, OSError) as exc:
        raise InputError(f"{label}: cannot decode compressed image ({msg.format!r}): {exc}") from exc
    return img


def color_rgb(msg: Any, label: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an rgb8/bgr8 Image or a JPEG/PNG CompressedImage."""
    if is_compressed(msg):
        return np.asarray(_open(msg, label).convert("RGB"), dtype=np.uint8).copy()
    if str(msg.encoding) not in COLOR_ENCODINGS:
        raise InputError(f"{label}: unsupported color encoding {msg.encoding!r} (supported: rgb8, bgr8)")
    return m.image_array(msg, label)


def depth_millimetres(depth_m: np.ndarray) -> np.ndarray:
    """16UC1 depth as the RealSense driver publishes it: metres (0 invalid) as uint16 millimetres, rounded and
    clipped to the 16-bit range."""
    return np.clip(np.rint(np.asarray(depth_m, np.float64) * 1000.0), 0, 65535).astype(np.uint16)


def depth_metres(msg: Any, label: str, units_m: float) -> np.ndarray:
    """(H, W) float32 depth in metres: integer encodings times ``units_m``, 32FC1 as is; NaN/inf -> 0."""
    if is_compressed(msg):
        fmt = str(msg.format)
        if not fmt.startswith(DEPTH_UNIT_ENCODINGS) or "compresseddepth" not in fmt.lower():
            raise InputError(f"{label}: unsupported compressed depth format {fmt!r} (supported: 16UC1 compressedDepth)")
        raw = np.asarray(_open(msg, label), dtype=np.uint16)
        return (raw * np.float32(units_m)).astype(np.float32)
    enc = str(msg.encoding)
    if enc == "32FC1":
        depth = m.image_array(msg, label).astype(np.float32)
        depth[~np.isfinite(depth) | (depth < 0)] = 0.0
        return depth
    if enc not in DEPTH_UNIT_ENCODINGS:
        raise InputError(f"{label}: unsupported depth encoding {enc!r} (supported: 16UC1, mono16, 32FC1)")
    return (m.image_array(msg, label) * np.float32(units_m)).astype(np.float32)
