stages:
  render:
    cmd: mvp render --out data/views --params params.yaml
    deps:
      - pipeline/render.py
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
