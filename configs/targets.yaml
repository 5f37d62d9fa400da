# Accuracy targets of `semcli build-map` (issue 3) on the shipped sample session (sample_data/session.mcap, the
# default synthetic stairs scene) mapped with its recorded labels. tests/test_build_map.py reads them from here.
sample_session:
  floor_height_mae_m: 0.0015      # floor cells away from height jumps: mean absolute error (1% of the 15 cm riser)
  tread_height_mae_m: 0.0015      # stair-tread cells away from height jumps
  semantic_cell_accuracy: 0.95    # share of observed cells whose class matches the ground-truth class grid
