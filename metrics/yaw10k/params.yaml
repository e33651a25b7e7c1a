camera:
  far_m: 3.0
  fovy_deg: 42.0
  height: 180
  near_m: 0.03
  width: 320
compute:
  scheduler: local
  workers: 2
evaluate:
  bootstrap: 2000
  correlation_views: 200
  declutter_rounds: 10
  detectors:
  - antipodal
  - tsdf
  grip_force_n: 20.0
  lift_m: 0.1
  novel_mesh_dir: null
  oracle_views: 32
  top_n: 5
  trials: 80
model:
  backbone_checkpoint: null
  centroids: 32
  dropout: 0.0
  fusion: transformer
  heads: 4
  input_frame: world
  layers: 2
  mask_base_width: 16
  modalities: points_mask
  point_encoders: pointnext_pointnet2
  width: 128
objects:
  default_extent_m: 0.075
  density_kg_m3: 400.0
  friction: 1.0
  mass_range_kg:
  - 0.05
  - 0.25
  max_grasp_width_m: 0.07
  mesh_dir: .venv/lib/python3.11/site-packages/pybullet_data/random_urdfs
  mesh_scale: 1.0
  min_height_m: 0.035
  n_novel: 18
  n_similar: 65
optimum:
  eps_scale: 1.5
  min_samples: 4
  top_m: 16
render:
  n_points: 2048
  n_views: 128
  save_masks: false
  scene_points: 2048
  scene_radius_m: 0.3
  scene_voxel_m: 0.01
  yaws_deg:
  - -30.0
  - -15.0
  - 0.0
  - 15.0
  - 30.0
results:
  bootstrap: 4000
  cgn_methods:
  - initial
  - optimized
  - label
  - heuristic
  - random
  cgn_trials: 150
  oracle_views: 16
  trials: 400
samples:
  chunk_size: 1
  colour_jitter: 0.25
  count: 11000
  depth_noise: false
  distractors: 0
  dropout_max: 0.2
  label: yaw
  light_dir_deg: 20.0
  light_intensity:
  - 0.3
  - 0.9
  mask_size: 96
  max_draws: 20
  n_points: 1024
  position_jitter_m:
  - -0.03
  - 0.03
  rgb: false
  rot_offset_deg: 3.0
  scale_levels: 3
  scale_range:
  - 0.9
  - 1.1
  shard_size: 256
  test_fraction: 0.1
  yaw_deg: 30.0
scene:
  compartment_depth_m: 0.3
  compartment_height_m: 0.3
  compartment_width_m: 0.36
  object_setback_m: 0.12
  table_height_m: 0.4
  variant: cabinet
  wall_thickness_m: 0.012
scoring:
  approach_angles: 4
  com_sigma_m: 0.03
  friction_mu: 0.5
  n_candidates: 256
  quality: grasp
  repeats: 2
  surface_points: 2000
  top_k: 10
  visible_tol_m: 0.004
seed: 0
train:
  backbone_lr: null
  batch_size: 32
  device: cpu
  epochs: 8
  gamma: 0.7
  lambda_rot: 0.1
  lr: 0.0005
  num_workers: 0
  shuffle_buffer: 1024
  step_size: 2
  weight_decay: 0.0001
views:
  azimuth_deg:
  - -60.0
  - 60.0
  distance_m:
  - 0.35
  - 0.6
  elevation_deg:
  - 0.0
  - 45.0
  max_tries: 200
