"""Camera sources for `semcli record`: the live RealSense D455 and an emulated one (same pyrealsense2 path)."""
