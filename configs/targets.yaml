# Accuracy targets of `semcli build-map` (issue 3) on the shipped sample session (sample_data/session.mcap, the
# default synthetic stairs scene) mapped with its recorded labels. tests/test_build_map.py reads them from here.
sample_session:
  floor_height_mae_m: 0.0015      # floor cells away from height jumps: mean absolute error (1% of the 15 cm riser)
  tread_height_mae_m: 0.0015      # stair-tread cells away from height jumps
  semantic_cell_accuracy: 0.95    # share of observed cells whose class matches the ground-truth class grid

# Segmentation regression figures (issue 4): the shipped lite checkpoint on the sample data set's test split, as
# measured by `semcli eval --model sample_data/segmenter.pt --data sample_data/dataset --split test --threads 1`
# (mask mAP 0.0993, AP50 0.1658, box mAP 0.1350 when recorded). tests/test_segmenter_regression.py fails below them.
segmenter:
  checkpoint: sample_data/segmenter.pt
  data: sample_data/dataset
  split: test
  mask_map: 0.098
  mask_ap50: 0.165
  box_map: 0.134
