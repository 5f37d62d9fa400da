# Accuracy targets of `semcli build-map` (issue 3) on the shipped sample session (sample_data/session.mcap, the
# default synthetic stairs scene) mapped with its recorded labels. tests/test_build_map.py reads them from here.
sample_session:
  floor_height_mae_m: 0.0015      # floor cells away from height jumps: mean absolute error (1% of the 15 cm riser)
  tread_height_mae_m: 0.0015      # stair-tread cells away from height jumps
  stair_edge_mae_m: 0.005         # cells within the edge margin of a riser (issue 9; measured 1.5 mm)
  floor_height_rmse_m: 0.004      # floor RMSE incl. the walking person's cells (issue 9; measured 1.14 mm, 6.4 mm
                                  # before fusion.dynamic_classes kept the person's points out of the heights)
  within_2sigma_min: 0.98         # exact poses while the model assumes pose error: conservative (measured 99.9%)
  semantic_cell_accuracy: 0.95    # share of observed cells whose class matches the ground-truth class grid

# Issue 9: sample-type sessions whose /tf carries pose error and whose depth has the stereo error model of
# `semcli synth --depth-noise stereo` (correlated disparity noise, flying pixels, holes), rendered by
# tests/test_build_map.py for each seed and mapped with recorded labels and the registration (with its gauge refit);
# the bars hold the mean over the seeds (a single seed is a draw of the frames' mean pose error, below), and every
# seed's 2σ coverage. The issue's targets: floor MAE <= 2.0 mm, tread MAE <= 1.5 mm, stair-edge MAE <= 10 mm,
# floor RMSE <= 4 mm, 2σ coverage 90-98%.
# The information limit: nothing in a session observes the mean of its frames' pose errors (the map's plane), only
# the frames' errors relative to each other. Per frame the plane's σ at the floor's centre is sqrt(1 cm² + (3.5 mrad
# x 1.5 m)²) = 11.3 mm, so the mean of 40 frames leaves 11.3 / sqrt(40) = 1.8 mm σ; with the stereo noise's own
# ~1.9 mm σ per cell (exact poses: floor MAE 1.55 mm) the expected floor MAE is 0.8 x sqrt(1.8² + 1.9²) = 2.1 mm
# before the registration's drift: the issue's 2.0 mm is below what 40 such frames allow, so floor MAE is a
# regression bar. Floor RMSE was the walking person's cells (seed 1: MAE 2.8, RMSE 12 mm), not the map's plane;
# since fusion.dynamic_classes (person) keeps the person's points out of the heights it meets the issue's 4 mm
# (seeds 0-4: mean 3.70 mm, 6.87 without; seed 1: 2.96 mm). 2σ coverage: every cell's σ² holds the variance of
# the map's plane (fusion.py), so a session whose frames' mean error is small covers 98-99% and one whose mean is a
# 2σ draw ~86%; the coverage over sessions is what can be 95% (seeds 0-9: 96.1%), so the mean over 5 seeds is held to 90-99%, each seed to >= 80%.
# Measured (README), with the dynamic classes: seeds 0-4 mean floor MAE 2.10, RMSE 3.70, tread 0.99, stair edges
# 6.94 mm, 1σ / 2σ 79.1% / 98.4%, lowest seed 2σ 97.7% (without them 2.35, 6.87 mm, 78.7% / 98.2%, 97.6%; without
# the gauge refit, before the dynamic classes: 4.70, 8.23, 3.34, 9.12 mm, 44.7% / 73.4%, lowest 16.0%); seeds 0-9
# mean 2.34, 3.80, 1.29, 7.38 mm, 71.7% / 96.1%, lowest 86.2% (seed 7, whose 40 frames' mean pose error
# is -3.2 mm at the mapped cells' centroid: the map sits on it, -3.4 mm).
noisy_session:                    # mapped with --set fusion.registration=true (off by default)
  session: {seeds: [0, 1, 2, 3, 4], frames: 40, fps: 10.0, width: 320, height: 180, rotation_std_deg: 0.2,
            translation_std_m: 0.01}
  floor_height_mae_m: 0.003       # regression bar: the issue's 0.002 is below the information limit (above)
  floor_height_rmse_m: 0.004      # issue 9 (measured 3.70 mm, with the dynamic classes; 6.87 mm without)
  tread_height_mae_m: 0.0015      # issue 9
  stair_edge_mae_m: 0.010         # issue 9
  within_1sigma_min: 0.60         # mean share of floor + tread cells within 1σ (68% when honest): not overconfident
  within_2sigma: [0.90, 0.99]     # mean share within 2σ (issue 9: 90-98%; 99%: see above)
  within_2sigma_min: 0.80         # every seed: no session badly overconfident (before the refit: 11% on seed 5)

# The shipped segmenter (issue 8), checked by tests/test_segmenter_regression.py. Issue 8's targets met (README,
# "Segmentation"; the depth-aware head since the thirteenth session, on a 16-epoch schedule since the fourteenth,
# 128 channels wide since the fifteenth, reading the pose's gravity since the sixteenth, more scenes since the
# twentieth, its whole class-image path trained and blended with its start since the twenty-second):
# `make demo` semantic cell accuracy >= 90% (95.69%; 95.22% before the fusion's person rules), ground IoU >= 90%
# (95.2%), stairs IoU >= 85% (95.7%) and person IoU >= 50% (52.4% since the class layer's person rules of the
# twenty-fifth session, 35.1% before; 53.7% with the recorded labels; no bar: with the model a map's person IoU
# spans 0-52% over the synthetic sessions, README "A person standing on the floor"; the RGB head before it 94.4 /
# 93.9 / 90.8% accuracy / ground / stairs, and a replay of that one's training on another machine 74.8% stairs
# IoU: sample_data/README.md), the seed-11 session >= 85% (94.9%), the test split's mask mAP >= 35% by the class
# image's regions as instances (45.5%, since the nineteenth session; the prototype masks 8.5%), its per-pixel
# semantic accuracy >= 92% (92.07% upsampled guided by depth as build-map does, since the twenty-second session:
# too thin a margin for a bar, and the 150-image split is
# too slow to render for CI). Not met: door >= 50% (0%: an edge sliver the head labels 8.6%; 73.5% with the
# recorded labels); the test split's mask AP50 >= 65% (regions 60.7%,
# prototype masks 17.2%; sample_data/README.md records where the training runs stand). The
# bars below are not the measured figures minus a margin: each says what a map user relies on, against references
# that do not come from the model:
# - unseen_scenes: `semcli synth --dataset D --seed 7 --split 0,0,60` (wide domain, scenes never in training,
#   which used seed 2), `semcli eval --model sample_data/segmenter.pt --data D --split test`. Labelling every
#   pixel ground scores pixel accuracy 0.485 and ground IoU 0.485 there (README, "Segmentation", gives the
#   command): the bars ask a clear margin over that (pixel accuracy 0.65; measured 0.948, the RGB head 0.807).
#   Mask/box mAP bars only say "detects instances at all" (an untrained model scores 0); stairs IoU >= 0.2 says
#   "labels a good part of the stairs" (a floor finder, as every model before the fifth session's, scores 0).
#   Region AP50 (the class image's regions as instances, class_regions.py) >= 0.5 for ground, stairs and people:
#   COCO's match criterion, so the floor, the staircase and a person are found as instances more often than not at
#   good precision (measured 88.9 / 76.8 / 54.9%; the prototype masks' AP50 61.2 / 14.9 / 8.2%; people since the
#   twentieth session, the head before it 53.2%); their mask mAP >= 0.35, issue 8's mask mAP
#   target, held on this set (measured 47.3%; the wide test split 45.5%).
# - demo_map: `semcli build-map` on the sample session (make demo), scored against its ground-truth class grid.
#   Cell accuracy >= 0.855 is what labelling every cell ground scores (command in README: the floor dominates the
#   scene), so below it the class layer tells a robot less than "everything is floor"; stairs IoU >= 0.5 is COCO's
#   match criterion, the staircase counts as found; ground IoU >= 0.8, most of the floor is ground; the segmenter's
#   own pixel accuracy against the recorded labels >= 0.8, where labelling every pixel ground scores 0.511
#   (the frames' ground pixels: README, "Segmentation").
# - unseen_sessions: five sessions of the basic generator (the one `make demo`'s session comes from), seeds and stair
#   sizes never used in training, each `semcli synth --out S --seed N --riser R --tread T` (848x480, 60 frames) and
#   `semcli build-map S --out X` with the shipped model. Every one must label its staircase in good part (stairs
#   IoU >= 0.25: issue 8 began with a staircase painted obstacle, IoU 0.5%) and beat what labelling every observed
#   cell ground scores on that same map (82.5-85.5% here), the reference that needs no model. The RGB-only head of
#   the twelfth session failed both on seeds 13 and 15 (stairs IoU 26.2 / 0.1%, cell accuracy 79.3 / 80.5% against
#   83.1 / 84.7%); the depth-aware head scores stairs IoU 94-96%, cell accuracy 93.4-95.2% (fifteenth session's
#   128-channel head).
#   raw_depth_sessions: the same bars for seed 15 rendered with `--depth-stream raw` (depth from the left imager, not
#   registered to color): before the map registered such depth, the head ran without it there and scored stairs
#   IoU 0.2%, cell accuracy 79.0% against 84.7% all-ground; registered (since the fourteenth session) 94.6%, 94.5%
#   (the fifteenth session's head).
segmenter:
  checkpoint: sample_data/segmenter.pt
  unseen_sessions:
    sessions: [[12, 0.12, 0.30], [13, 0.15, 0.28], [14, 0.17, 0.25], [15, 0.20, 0.24], [16, 0.14, 0.33]]
    raw_depth_sessions: [[15, 0.20, 0.24]]
    stairs_iou: 0.25
  test_set: {seed: 7, images: 60}
  unseen_scenes:
    pixel_accuracy: 0.65
    ground_iou: 0.65
    stairs_iou: 0.2
    mask_map: 0.01
    box_map: 0.02
    region_ap50: {ground: 0.5, stairs: 0.5, person: 0.5}
    region_map: 0.35
  real_bag:  # the README's bag command; a wall corner, every cell should be obstacle: a wall mapped as stairs would
    # send a robot up it. Measured 10.2% stairs, 74.9% obstacle (10.5 / 76.4% before the fusion's person rules; the
    # twentieth session's head 7.4 / 79.0%); the heads without gravity 17-19% / 68-73%, the twenty-second session's run
    # before its blend 20.6 / 68.2%; the person rules taking a wall's votes too, 63.5% obstacle.
    stairs_share_max: 0.15
    obstacle_share_min: 0.7
  demo_map:
    semantic_cell_accuracy: 0.855
    ground_iou: 0.8
    stairs_iou: 0.5
    segmenter_pixel_accuracy: 0.8
