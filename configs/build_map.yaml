# semcli build-map: the default configuration (every key, with the values declared in semcli/config.py;
# validated, unknown keys are errors).
# A file passed with --config only needs the keys it changes; --set key.path=value overrides one value.

map:
  size: null                # null: unbounded (tiles allocated where points land); [x, y] in metres: a bound
  resolution: 0.02          # metres per cell
  center: auto              # [x, y] in the map frame, or auto: a quarter of the smaller side ahead of the first camera
                            # (unbounded: places the cell grid as for a 12 m box)

segmenter:
  kind: model               # model (YOLACT checkpoint) | recorded (a synthetic session's per-pixel labels)
  model: null               # checkpoint for kind: model; null = sample_data/segmenter.pt
  score_threshold: 0.3      # detections below this score are dropped
  depth_guide: 0.05         # relative depth scale of the depth-guided upsampling of the head's labels (0: bilinear)

cloud:
  min_depth: 0.3            # metres; nearer pixels are dropped (D455 minimum range is about 0.4 m at 848x480)
  max_depth: 3.5            # metres; σ_z ≈ 0.00188·z² is 2.3 cm here: farther walls smear over the floor
  stride: 1                 # use every n-th pixel in u and v
  min_incidence_deg: 5.0    # drop mixed (flying) pixels: depth jumps to a neighbour steeper than this grazing angle

pose:
  source: tf                # tf (the session's /tf) | static (height, pitch, roll below) | imu (gravity + height)
  height: 0.5               # camera height above the floor in metres (static and imu), 0 < height <= 10
  pitch_deg: 30.0           # downward tilt of the optical axis (static)
  roll_deg: 0.0             # roll about the optical axis (static)
  rotation_std_deg: 0.2     # std of each pose rotation angle, for the height variance
  translation_std_m: 0.01   # std of the pose's vertical position (m); SLAM /tf is good to about a centimetre

sensor:                     # axial σ = a + b(z−c)² + d·z^e, lateral σ = lateral·z (m, z in m); D455 defaults
  a: 0.0
  b: 0.0018839043918521133  # 0.08 px subpixel / (447 px focal · 0.095 m baseline): σ_z ≈ 0.00188·z² (Intel)
  c: 0.0
  d: 0.0
  e: 1.0
  lateral: 0.0003355704697986577  # 0.15 px / 447 px

fusion:                     # semcli/pipeline/fusion.py documents the model
  initial_variance: 0.01    # m², prior σh² of a cell at its first observation (the paper's 0.01)
  min_variance: 1.0e-6      # m², variance clamps
  max_variance: 0.01
  mahalanobis_threshold: 2.5  # gate on |p − h| / sqrt(σh² + σp²) (as elevation_mapping)
  outlier_policy: inflate   # inflate | keep_higher
  multi_height_noise: 0.003 # m² added to a cell per gated frame (inflate)
  cluster_gate: 3.5         # gate of one point against a height cluster of its frame in its cell
  upper_min_points: 3       # points an upper height cluster of one frame needs to be the cell's measurement,
  upper_min_share: 0.5      # and its share of the lower cluster's points (else the larger cluster is taken)
  registration: false       # register each frame's heights against the map (z, roll, pitch): for per-frame pose error
  registration_max_variance: 2.5e-4  # m², map cells at most this uncertain support the registration
  registration_min_cells: 100  # support cells a frame needs to be registered
  registration_bound: 4.0   # a fitted offset beyond this many σ of the pose and map errors is not corrected
  gauge_refit: true         # with registration: move the map to the mean of all frames' planes refitted at the end
  visibility_rays: 1000     # rays per frame traced to clear cells they see through (0 = off)
  visibility_margin: 0.05   # m a ray must pass below a cell (beyond gate·σh) to see through it
  dynamic_classes: [person] # classes that move: class evidence only, no height (the terrain shows what they hid)
  dynamic_top_margin: 0.1   # m: where a dynamic class has a cell's top point, ground/stairs this far below don't vote
  dynamic_ground_search: 0.1  # m: a cell only dynamic points reached, within the margin of the terrain this near, doesn't vote
  class_dominance: 0.8      # a cell's class is the dominant one above this share of its evidence, else obstacle
  merge_walkable: true      # no class dominates but ground + stairs do: the larger of the two, not obstacle
  dynamic_share: 0.5        # no class dominates but a person + ground/stairs do: the person's if it holds this share
  dynamic_closing: 0.04     # m: floor cells in a gap up to twice this wide between a person's cells are the person's
  class_decay: 0.9          # decay of a cell's class evidence per observed frame, so a person who walked away fades
  dynamic_decay: 0.7        # decay of a dynamic class's evidence per frame that sees its cell without it (the trail)

colors:                     # #rrggbb per map class
  ground: "#9e9e9e"
  stairs: "#1f77b4"
  person: "#d62728"
  door: "#8c564b"
  obstacle: "#ff7f0e"

frames:
  step: 1                   # map every step-th frame
  max: null                 # at most this many frames (null = all)

robot:                      # limits for geometric traversability (semcli/pipeline/traversability.py)
  max_step: 0.2             # m, highest edge the robot steps up (stairs are traversable when the riser is lower)
  max_slope_deg: 35.0       # steepest inclination of the ground under the footprint (common stairs: 25-35°)
  max_roughness: 0.05       # m, RMS deviation of the ground from its local median under the footprint
  footprint_radius: 0.3     # m, the disc the robot occupies; slope, step and roughness are taken over it
  step_radius: 0.05         # m, window of the step filter: wider than a blurred edge, narrower than half a tread

inpaint:                    # cv2.inpaint of small holes in the height layer (marked in the inpainted layer)
  max_hole_area: 0.04       # m², largest enclosed unobserved region that is filled (0 = off)
  radius: 0.1               # m, neighbourhood each filled cell draws from

checks:                     # plausibility checks of a run (semcli/pipeline/checks.py)
  strict: false             # warnings are errors, exit 1 at the first (--strict)
  gravity_tolerance_deg: 10.0  # warn when the map's z is farther than this from the measured up (IMU, else planes)
  height_range: [-3.0, 5.0] # metres; warn when more than 1% of the mapped cells lie outside

outputs:                    # which file holds the map's layers (README, "map.npz or map_tiles.npz")
  map_file: auto            # auto | dense (map.npz: arrays of the whole box) | tiles (map_tiles.npz: the observed tiles)
  dense_max_cells: 4194304  # auto: map.npz up to this many cells in the box (~250 MB loaded), map_tiles.npz above
