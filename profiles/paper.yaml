# The paper's profile (MVPNet §III-A, §IV-B): apply with `make paper`
# (= dvc exp run -S key=value for every key below; params.yaml itself is left unchanged).
camera:
  width: 1280
  height: 720
render:
  n_views: 1500
scoring:
  repeats: 5
  top_k: 10
optimum:
  top_m: 800
  min_samples: 10
samples:
  count: 17000
model:
  width: 256
  layers: 4
  heads: 8
  centroids: 64
  mask_base_width: 64
train:
  epochs: 100
  batch_size: 16
  lr: 5.0e-05
  step_size: 20
  gamma: 0.7
evaluate:
  trials: 250
