# The six stages of mvp.  Each lists only the code it runs and the params it reads
# (compute.* is deliberately absent: it cannot change a byte of any output).
stages:
  render:
    cmd: mvp render --out data/views --params params.yaml
    deps:
      - pipeline/render.py
      - pipeline/rng.py
      - pipeline/clouds.py
      - pipeline/views.py
      - pipeline/geometry.py
      - pipeline/sim
      - pipeline/config.py
      - ${objects.mesh_dir}
    params:
      - seed
      - objects
      - scene
      - camera
      - views
      - render
    outs:
      - data/views

  score:
    cmd: mvp score --views data/views --scores data/scores --params params.yaml
    deps:
      - data/views
      - pipeline/scoring.py
      - pipeline/rng.py
      - pipeline/quality
      - pipeline/geometry.py
      - pipeline/config.py
      - pipeline/grasps/antipodal.py
      - pipeline/grasps/collision.py
      - pipeline/grasps/gripper.py
      - pipeline/grasps/types.py
      - ${objects.mesh_dir}
    params:
      - seed
      - objects.mesh_dir
      - scoring
    outs:
      - data/scores

  optimum:
    cmd: mvp optimum --views data/views --scores data/scores --optima data/optima.json --plots plots/views --params params.yaml
    deps:
      - data/views
      - data/scores
      - pipeline/optimum.py
      - pipeline/rng.py
      - pipeline/config.py
    params:
      - optimum
    outs:
      - data/optima.json
      - plots/views

  samples:
    cmd: mvp samples --optima data/optima.json --out data/samples.zarr --summary metrics/samples.json --params params.yaml
    deps:
      - data/optima.json
      - pipeline/dataset/samples.py
      - pipeline/dataset/preprocess.py
      - pipeline/render.py
      - pipeline/rng.py
      - pipeline/clouds.py
      - pipeline/views.py
      - pipeline/geometry.py
      - pipeline/config.py
      - pipeline/sim
      - ${objects.mesh_dir}
    params:
      - seed
      - objects
      - scene
      - camera
      - views
      - samples
    outs:
      - data/samples.zarr
    metrics:
      - metrics/samples.json:
          cache: false

  train:
    cmd: mvp train --samples data/samples.zarr --model-out models/mvpnet.pt --metrics metrics/train.json --live-dir dvclive/train --params params.yaml
    deps:
      - data/samples.zarr
      - pipeline/model
      - pipeline/training.py
      - pipeline/dataset/loader.py
      - pipeline/dataset/preprocess.py
      - pipeline/inference.py
      - pipeline/sim/camera.py
      - pipeline/geometry.py
      - pipeline/config.py
    params:
      - seed
      - model
      - train
    outs:
      - models/mvpnet.pt
    metrics:
      - metrics/train.json:
          cache: false
    plots:
      - dvclive/train/plots/metrics:
          x: step
          cache: false

  evaluate:
    cmd: mvp evaluate --checkpoint models/mvpnet.pt --optima data/optima.json --samples data/samples.zarr --metrics metrics/evaluate.json --report reports/evaluate.md --plots plots/evaluate --params params.yaml
    deps:
      - models/mvpnet.pt
      - data/optima.json
      - data/samples.zarr
      - pipeline/evaluation
      - stages/evaluate.py
      - stages/_common.py
      - pipeline/errors.py
      - pipeline/io.py
      - pipeline/parallel.py
      - pipeline/dataset/schema.py
      - pipeline/metrics.py
      - pipeline/grasps
      - pipeline/quality
      - pipeline/inference.py
      - pipeline/model
      - pipeline/dataset/samples.py
      - pipeline/dataset/preprocess.py
      - pipeline/render.py
      - pipeline/rng.py
      - pipeline/clouds.py
      - pipeline/views.py
      - pipeline/geometry.py
      - pipeline/config.py
      - pipeline/sim
      - ${objects.mesh_dir}
    params:
      - seed
      - objects
      - scene
      - camera
      - views
      - render
      - samples
      - scoring
      - model
      - evaluate
    outs:
      - reports/evaluate.md:
          cache: false
      - plots/evaluate
    metrics:
      - metrics/evaluate.json:
          cache: false
