# semcli build-map: the default configuration (every key; validated, unknown keys are errors).
# A file passed with --config only needs the keys it changes; --set key.path=value overrides one value.

map:
  size: [12.0, 12.0]        # x and y extent in metres
  resolution: 0.02          # metres per cell
  center: auto              # [x, y] in the map frame, or auto: a quarter of the smaller side ahead of the first camera

segmenter:
  kind: model               # model (YOLACT checkpoint) | recorded (a synthetic session's per-pixel labels)
  model: null               # checkpoint for kind: model; null = sample_data/segmenter.pt
  score_threshold: 0.3      # detections below this score are dropped

cloud:
  min_depth: 0.3            # metres; nearer pixels are dropped (D455 minimum range is about 0.4 m at 848x480)
  max_depth: 3.5            # metres; σ_z ≈ 0.00188·z² is 2.3 cm here: farther walls smear over the floor
  stride: 1                 # use every n-th pixel in u and v

pose:
  source: tf                # tf (the session's /tf) | static (height, pitch, roll below) | imu (gravity + height)
  height: 0.5               # camera height above the floor in metres (static and imu)
  pitch_deg: 30.0           # downward tilt of the optical axis (static)
  roll_deg: 0.0             # roll about the optical axis (static)
  rotation_std_deg: 0.2     # std of each pose rotation angle, for the height variance

sensor:                     # axial σ = a + b(z−c)² + d·z^e, lateral σ = lateral·z (m, z in m)
  a: null                   # null = the D455 default in semcli/pipeline/height.py (σ_z ≈ 0.00188·z², with sources)
  b: null
  c: null
  d: null
  e: null
  lateral: null

fusion:                     # null = the default in semcli/pipeline/fusion.py (documented there)
  initial_variance: null    # m², prior σh² of a cell at its first observation (0.01)
  min_variance: null        # m², variance clamps
  max_variance: null
  mahalanobis_threshold: null  # gate on |p − h| / sqrt(σh² + σp²) (2.5, as elevation_mapping)
  outlier_policy: null      # inflate | keep_higher
  multi_height_noise: null  # m² added to a cell per gated frame (inflate)
  class_dominance: null     # a cell's class is the dominant one above this share of its evidence, else obstacle (0.8)
  class_decay: null         # decay of a cell's class evidence per observed frame, so a person who walked away fades

colors:                     # #rrggbb per map class
  ground: "#9e9e9e"
  stairs: "#1f77b4"
  person: "#d62728"
  door: "#8c564b"
  obstacle: "#ff7f0e"

frames:
  step: 1                   # map every step-th frame
  max: null                 # at most this many frames (null = all)
