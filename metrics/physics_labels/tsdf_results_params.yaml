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
  mass_range_kg:
  - 0.05
  - 0.25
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
  azimuth_deg:
  - -60.0
  - 60.0
  elevation_deg:
  - 0.0
  - 45.0
  distance_m:
  - 0.35
  - 0.6
  max_tries: 200
render:
  n_views: 128
  n_points: 2048
  scene_points: 2048
  scene_radius_m: 0.3
  scene_voxel_m: 0.01
  save_masks: false
  yaws_deg:
  - 0.0
scoring:
  quality: physics_tsdf
  repeats: 2
  top_k: 10
  friction_mu: 0.5
  n_candidates: 256
  approach_angles: 4
  surface_points: 2000
  visible_tol_m: 0.004
  com_sigma_m: 0.03
optimum:
  top_m: 4
  eps_scale: 1.5
  min_samples: 4
  ranked: 32
samples:
  count: 6000
  test_fraction: 0.1
  shard_size: 256
  chunk_size: null
  n_points: 1024
  mask_size: 96
  dropout_max: 0.2
  yaw_deg: 30.0
  position_jitter_m:
  - -0.03
  - 0.03
  scale_range:
  - 0.9
  - 1.1
  scale_levels: 3
  rot_offset_deg: 3.0
  depth_noise: false
  rgb: false
  light_intensity:
  - 0.3
  - 0.9
  light_dir_deg: 20.0
  colour_jitter: 0.25
  distractors: 0
  max_draws: 20
  label: eq1
  wall_share: 0.0
  scene_views: 16
  scene_scores: false
model:
  modalities: points_mask
  point_encoders: pointnext_pointnet2
  fusion: transformer
  input_frame: world
  privileged_pose: false
  critic: false
  width: 128
  layers: 2
  heads: 4
  centroids: 32
  mask_base_width: 16
  dropout: 0.0
  backbone_checkpoint: null
train:
  epochs: 5
  batch_size: 32
  lr: 0.0005
  backbone_lr: null
  weight_decay: 0.0001
  step_size: 1
  gamma: 0.7
  lambda_rot: 0.1
  critic_weight: 0.01
  num_workers: 0
  shuffle_buffer: 1024
  device: cpu
  seed: null
evaluate:
  trials: 80
  top_n: 5
  oracle_views: 32
  critic_views: 64
  grip_force_n: 20.0
  lift_m: 0.1
  bootstrap: 2000
  correlation_views: 200
  declutter_rounds: 10
  detectors:
  - tsdf
  novel_mesh_dir: null
  methods:
  - initial
  - optimized
  - random
  - heuristic
  - oracle
  - label
  - world_mean
  - label_yaw
results:
  trials: 400
  oracle_views: 16
  bootstrap: 4000
  cgn_trials: 150
  cgn_methods:
  - initial
  - optimized
  - label
  - heuristic
  - random
compute:
  scheduler: local
  workers: 2
