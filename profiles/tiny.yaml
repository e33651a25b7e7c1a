# Tiny profile for the tests: a handful of user meshes, few views, a small model.
seed: 0
objects:
  mesh_dir: tests/meshes
  mesh_scale: 0.01
  n_similar: 65
  n_novel: 18
scene:
  variant: cabinet
camera:
  width: 160
  height: 90
  fovy_deg: 42.0
views:
  azimuth_deg: [-60.0, 60.0]
  elevation_deg: [0.0, 45.0]
  distance_m: [0.35, 0.6]
render:
  n_views: 12
  n_points: 512
  scene_points: 512
scoring:
  quality: grasp
  repeats: 1
  top_k: 5
optimum:
  top_m: 8
  min_samples: 3
samples:
  count: 48
  shard_size: 16
  n_points: 128
  mask_size: 32
model:
  width: 32
  layers: 1
  heads: 2
  centroids: 8
  mask_base_width: 4
train:
  epochs: 2
  batch_size: 8
  step_size: 20           # the tiny runs' schedule before the default became 2 (no decay in 2 epochs)
evaluate:
  trials: 3
  top_n: 5                # the score stage lists these three (scoring.quality: physics), so DVC needs them here
  grip_force_n: 20.0
  lift_m: 0.1
  oracle_views: 4
  correlation_views: 10
  declutter_rounds: 1
  methods: null   # every registered relook, so the tests run them all
results:
  trials: 3
  oracle_views: 2
  bootstrap: 200
compute:
  scheduler: synchronous
  workers: 1
