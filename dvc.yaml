# The six stages of mvp.  Each lists exactly the code it imports (tests/test_dvc_deps.py walks each
# stage command's import graph and compares) and the params it reads (compute.* is deliberately
# absent: it cannot change a byte of any output).
stages:
  render:
    cmd: mvp render --out data/views --params params.yaml
    deps:
      - stages/render.py
      - stages/__init__.py
      - stages/_common.py
      - pipeline/clouds.py
      - pipeline/config.py
      - pipeline/dataset/schema.py
      - pipeline/errors.py
      - pipeline/geometry.py
      - pipeline/io.py
      - pipeline/isa.py
      - pipeline/model/frames.py
      - pipeline/model/mvpnet.py
      - pipeline/model/pointnet2.py
      - pipeline/model/pointnext.py
      - pipeline/model/registry.py
      - pipeline/model/resnet.py
      - pipeline/parallel.py
      - pipeline/render.py
      - pipeline/rng.py
      - pipeline/sim
      - pipeline/views.py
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
      - stages/score.py
      - stages/__init__.py
      - stages/_common.py
      - pipeline/config.py
      - pipeline/dataset/schema.py
      - pipeline/errors.py
      - pipeline/geometry.py
      - pipeline/grasps/antipodal.py
      - pipeline/grasps/collision.py
      - pipeline/grasps/contact_graspnet.py
      - pipeline/grasps/gripper.py
      - pipeline/grasps/physics.py
      - pipeline/grasps/tsdf_detector.py
      - pipeline/grasps/types.py
      - pipeline/io.py
      - pipeline/isa.py
      - pipeline/model/frames.py
      - pipeline/model/mvpnet.py
      - pipeline/model/pointnet2.py
      - pipeline/model/pointnext.py
      - pipeline/model/registry.py
      - pipeline/model/resnet.py
      - pipeline/parallel.py
      - pipeline/quality
      - pipeline/rng.py
      - pipeline/scoring.py
      - pipeline/sim/camera.py
      - pipeline/sim/catalog.py
      - pipeline/sim/layout.py
      - pipeline/sim/names.py
      - pipeline/sim/scene.py
      - ${objects.mesh_dir}
    params:
      - seed
      - objects  # scoring.quality: physics rebuilds each object (mass, friction) in the scene
      - scene
      - camera
      - scoring
      - evaluate.grip_force_n  # physics: the evaluation's gripper and its top-n
      - evaluate.lift_m
      - evaluate.top_n
    outs:
      - data/scores

  optimum:
    cmd: mvp optimum --views data/views --scores data/scores --optima data/optima.json --plots plots/views --params params.yaml
    deps:
      - data/views
      - data/scores
      - stages/optimum.py
      - stages/__init__.py
      - stages/_common.py
      - pipeline/config.py
      - pipeline/dataset/schema.py
      - pipeline/errors.py
      - pipeline/geometry.py
      - pipeline/grasps/antipodal.py
      - pipeline/grasps/collision.py
      - pipeline/grasps/contact_graspnet.py
      - pipeline/grasps/gripper.py
      - pipeline/grasps/physics.py
      - pipeline/grasps/tsdf_detector.py
      - pipeline/grasps/types.py
      - pipeline/io.py
      - pipeline/isa.py
      - pipeline/model/frames.py
      - pipeline/model/mvpnet.py
      - pipeline/model/pointnet2.py
      - pipeline/model/pointnext.py
      - pipeline/model/registry.py
      - pipeline/model/resnet.py
      - pipeline/optimum.py
      - pipeline/parallel.py
      - pipeline/quality
      - pipeline/rng.py
      - pipeline/scoring.py
      - pipeline/sim/camera.py
      - pipeline/sim/catalog.py
      - pipeline/sim/layout.py
      - pipeline/sim/names.py
      - pipeline/sim/scene.py
    params:
      - optimum
    outs:
      - data/optima.json
      - plots/views

  samples:
    cmd: mvp samples --optima data/optima.json --out data/samples.zarr --summary metrics/samples.json --params params.yaml
    deps:
      - data/optima.json
      - stages/samples.py
      - stages/__init__.py
      - stages/_common.py
      - pipeline/clouds.py
      - pipeline/config.py
      - pipeline/dataset/preprocess.py
      - pipeline/dataset/samples.py
      - pipeline/dataset/schema.py
      - pipeline/errors.py
      - pipeline/geometry.py
      - pipeline/grasps/antipodal.py
      - pipeline/grasps/collision.py
      - pipeline/grasps/contact_graspnet.py
      - pipeline/grasps/gripper.py
      - pipeline/grasps/physics.py
      - pipeline/grasps/tsdf_detector.py
      - pipeline/grasps/types.py
      - pipeline/io.py
      - pipeline/isa.py
      - pipeline/model/frames.py
      - pipeline/model/mvpnet.py
      - pipeline/model/pointnet2.py
      - pipeline/model/pointnext.py
      - pipeline/model/registry.py
      - pipeline/model/resnet.py
      - pipeline/parallel.py
      - pipeline/quality
      - pipeline/render.py
      - pipeline/rng.py
      - pipeline/sim
      - pipeline/views.py
      - ${objects.mesh_dir}
    params:
      - seed
      - objects
      - scene
      - camera
      - views
      - render
      - samples
      - scoring  # samples.label: scene scores its candidate views
      - evaluate.grip_force_n  # ... with the evaluation's gripper under scoring.quality: physics
      - evaluate.lift_m
      - evaluate.top_n
    outs:
      - data/samples.zarr
    metrics:
      - metrics/samples.json:
          cache: false

  train:
    cmd: mvp train --samples data/samples.zarr --model-out models/mvpnet.pt --metrics metrics/train.json --live-dir dvclive/train --params params.yaml
    deps:
      - data/samples.zarr
      - stages/train.py
      - stages/__init__.py
      - stages/_common.py
      - pipeline/config.py
      - pipeline/dataset/loader.py
      - pipeline/dataset/preprocess.py
      - pipeline/dataset/schema.py
      - pipeline/errors.py
      - pipeline/geometry.py
      - pipeline/inference.py
      - pipeline/io.py
      - pipeline/isa.py
      - pipeline/model/ensemble.py
      - pipeline/model/loss.py
      - pipeline/model/frames.py
      - pipeline/model/mvpnet.py
      - pipeline/model/pointnet2.py
      - pipeline/model/pointnext.py
      - pipeline/model/registry.py
      - pipeline/model/resnet.py
      - pipeline/model/traced.py
      - pipeline/rng.py
      - pipeline/sim/camera.py
      - pipeline/training.py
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
      - stages/evaluate.py
      - stages/__init__.py
      - stages/_common.py
      - pipeline/clouds.py
      - pipeline/config.py
      - pipeline/dataset/preprocess.py
      - pipeline/dataset/samples.py
      - pipeline/dataset/schema.py
      - pipeline/errors.py
      - pipeline/evaluation
      - pipeline/geometry.py
      - pipeline/grasps
      - pipeline/inference.py
      - pipeline/io.py
      - pipeline/isa.py
      - pipeline/metrics.py
      - pipeline/model/ensemble.py
      - pipeline/model/frames.py
      - pipeline/model/mvpnet.py
      - pipeline/model/pointnet2.py
      - pipeline/model/pointnext.py
      - pipeline/model/registry.py
      - pipeline/model/resnet.py
      - pipeline/model/traced.py
      - pipeline/parallel.py
      - pipeline/quality
      - pipeline/render.py
      - pipeline/rng.py
      - pipeline/sim
      - pipeline/views.py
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
