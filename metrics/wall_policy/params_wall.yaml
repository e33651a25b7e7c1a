# mvp default profile: runs end to end on a 2-core laptop.  The paper profile is
# profiles/paper.yaml (make paper); the tests use profiles/tiny.yaml.
seed: 0
objects:
  mesh_dir: .venv/lib/python3.11/site-packages/pybullet_data/random_urdfs
  mesh_scale: 1.0
  default_extent_m: 0.075
  max_grasp_width_m: 0.07
  min_height_m: 0.035
  n_similar: 65
  n_novel: 18
  density_kg_m3: 400.0
  mass_range_kg: [0.05, 0.25]
  friction: 1.0
scene:
  variant: cabinet
  table_height_m: 0.4
  compartment_width_m: 0.36
  compartment_depth_m: 0.3
  compartment_height_m: 0.3
  wall_thickness_m: 0.012
  object_setback_m: 0.12
camera:
  width: 320
  height: 180
  fovy_deg: 42.0
  near_m: 0.03
  far_m: 3.0
views:
  azimuth_deg: [-60.0, 60.0]
  elevation_deg: [0.0, 45.0]
  distance_m: [0.35, 0.6]
  max_tries: 200
render:
  n_views: 128
  n_points: 2048
  scene_points: 2048
  scene_radius_m: 0.3
  scene_voxel_m: 0.01
  save_masks: false
  yaws_deg: [0.0]         # object yaws rendered (deg from the canonical pose); several give an optimum per yaw (docs/yaw_labels.md)
scoring:
  quality: grasp          # registered name or package.module:function
  repeats: 2              # detections per view (paper 5)
  top_k: 10               # mean of the top-k grasp scores (paper 10)
  friction_mu: 0.5
  n_candidates: 256
  approach_angles: 4
  surface_points: 2000
  visible_tol_m: 0.004
  com_sigma_m: 0.03       # antipodal: score x exp(-(d/sigma)^2), d = closing line to the estimated centre of mass
  refine: null            # a second quality (physics) on each object's refine_top best views by `quality`, the others 0 (docs/physics_labels.md)
  refine_top: 32
optimum:
  top_m: 4                # <= 4: each object's best single view (docs/results.md "Best-view labels", session 14); paper 800 of 1500; 16 = the previous default
  eps_scale: 1.5          # DBSCAN eps = eps_scale x median 4-NN distance of the top-M views
  min_samples: 4
  ranked: 32              # best views kept per object in optima.json: samples.label eq1_admissible's candidates
samples:
  count: 6000             # total samples (paper 17k); 3000 until session 21 (docs/results.md, "The 6000-sample default")
  test_fraction: 0.1
  shard_size: 256
  chunk_size: null        # samples per Zarr chunk in a shard; null = the whole shard (1: a chunk per sample, 42x slower to read: benchmarks/store_read.py)
  n_points: 1024
  mask_size: 96
  dropout_max: 0.2
  yaw_deg: 30.0
  position_jitter_m: [-0.03, 0.03]
  scale_range: [0.9, 1.1]
  scale_levels: 3
  rot_offset_deg: 3.0
  depth_noise: false
  rgb: false              # also store the randomised RGB frame (lighting and colours touch only RGB)
  light_intensity: [0.3, 0.9]
  light_dir_deg: 20.0
  colour_jitter: 0.25
  distractors: 0
  max_draws: 200         # session 50: a wall pose takes about 5.5 draws (the default: 20)
  label: eq1_admissible   # session 50, the wall network (the default: eq1) | eq1: canonical optimum + Eq. 1 (paper) | eq1_admissible / eq1_nearest: the best / nearest ranked view admissible at the pose | yaw: the optimum of the nearest render.yaws_deg bin | world: kept fixed in the world
                          # | scene: the best of scene_views views scored in the sample's own scene (docs/scene_labels.md)
  wall_share: 1.0         # session 50: every sample at a wall pose (the default: 0.0)

  scene_views: 16         # candidate views per sample for label: scene (the oracle's count in make results)
  scene_scores: false     # also store each sample's scene_views candidates and their scores in its own scene: a model.critic's targets (docs/critic.md)
model:
  modalities: points_mask           # points_mask | points | mask
  point_encoders: pointnext_pointnet2   # | pointnext | pointnet2 | pointnet2_mlp | pointnext_mlp
  fusion: transformer               # | mlp
  input_frame: world                # | camera (paper) | gravity: world = the cloud in the world axes, centred on the camera
  privileged_pose: false            # true: the sim-only ceiling, the object's true pose as one more input (docs/architecture.md)
  critic: false                     # true: also a head that scores candidate views, trained on samples.scene_scores (docs/critic.md)
  width: 128
  layers: 2
  heads: 4
  centroids: 32
  mask_base_width: 16
  dropout: 0.0
  backbone_checkpoint: null
train:
  epochs: 5               # 6000 samples x 5 = 27k sample passes (3000 x 8 = 21.6k before session 21)
  batch_size: 32
  lr: 0.0005
  backbone_lr: null       # null = train.lr (from scratch); 5e-6 with a pre-trained backbone
  weight_decay: 0.0001
  step_size: 1           # paper: x0.7 every 20 of 100 epochs; compressed to every epoch of the 5 here
  gamma: 0.7
  lambda_rot: 0.1         # Eq. 3 weight of the rotation term (1.0 let it dominate the loss ~12x)
  critic_weight: 0.01     # weight of a model.critic head's loss (1 = a constant score); read only with model.critic
  holdout_objects: 0      # >0: leave this many training objects out, score them each epoch (docs/holdout.md)
  num_workers: 0
  shuffle_buffer: 1024
  device: cpu
  seed: null              # null = the global seed; another number retrains on the same samples
evaluate:
  trials: 80              # per group (paper 250)
  top_n: 5
  oracle_views: 32
  critic_views: 64        # candidates a model.critic checkpoint scores in the critic relook (none rendered)
  grip_force_n: 20.0
  lift_m: 0.1
  bootstrap: 2000
  correlation_views: 200
  declutter_rounds: 10
  detectors: [antipodal, tsdf]
  novel_mesh_dir: null    # a folder of .obj/.stl to evaluate as the novel group (null: catalog's);
                          # DVC tracks this path, not the folder's files: after editing them, `dvc repro -f evaluate`
  # the relooks this stage runs, initial first (null = every registered one); optimized_aimed and
  # label_world, two designs the README measured and did not adopt, run in `make results` (or add them)
  methods: [initial, optimized, random, heuristic, oracle, label, world_mean, label_yaw]
results:                  # `make results` (not a DVC stage): the evaluation at power
  trials: 400             # paired trials per group: ±4.5 SR-5 points against initial (360 gave ±4.50 once)
  oracle_views: 16
  bootstrap: 4000
  cgn_trials: 150         # Contact-GraspNet's paired trials per group (its own pass, first trials' scenes; 0 = off)
  cgn_methods: [initial, optimized, label, heuristic, random]
compute:
  scheduler: local
  workers: 2
  paused_limit_s: 300     # a map whose dask workers all stay paused at their memory limit this long stops with an error
