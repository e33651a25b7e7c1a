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
  scene_radius_m: 0.15
  scene_voxel_m: 0.006
  save_masks: false
compute:
  scheduler: local
  workers: 2
