"""Synthetic D455 sessions and COCO data sets with exact ground truth (open3d ray casting over labelled meshes)."""
