"""The staged pipeline every command shares, modules in the order data flows:

source (frames from a recording) -> segment (class image) -> cloud (semantic point cloud)
-> height (map-frame heights + variances) -> fusion (Kalman elevation + semantic layers) -> export.
"""
