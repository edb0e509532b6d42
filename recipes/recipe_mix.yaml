# Recipe (d) of "Which data trains the better model" (benchmarks/recipes.py,
# docs/training.md): a mix of (a) and (b) in one spec, the same 10,000 images:
# half recipe (a)'s kind (2,500 renders and 2,500 Cut-and-Paste composites),
# half recipe (b)'s (500 physically placed scenes of 10 views, pyrender), each
# part drawn as in its own recipe. At this scale it is the benchmark's
# --scale gpu; the benchmark's CPU scale renders it smaller with --set.
#   pvnet-data render recipes/recipe_mix.yaml
#   pvnet-data train recipes/recipe_mix.yaml --out runs/mix
schema: 1
name: recipe_mix
seed: 13
objects:
  - {id: 1, name: demo_duck, mesh: assets/demo_object.obj, units: m, symmetric: false}
keypoints: {count: 8}
camera:
  width: 640
  height: 480
  K: [[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]]   # LINEMOD's
backgrounds: {dir: null}            # procedural backgrounds and room textures
renders:
  count: 2500                       # a quarter of the images
  viewpoints:
    elevation_deg: [-90, 90]
    azimuth_deg: [0, 360]
    inplane_deg: [-180, 180]
    distance_m: [0.4, 1.0]
    center_jitter_px: 40
  lighting:
    count: [1, 2]
    intensity: [2.0, 6.0]
    angle_from_camera_deg: [0, 70]
    distance_m: [1.0, 2.0]
    ambient: [0.15, 0.45]
    color_jitter: 0.1
composites:
  count: 2500                       # a quarter
  instances: [1, 4]
  distractors: {dir: null, count: [0, 2]}
  source: render
  scale: [0.8, 1.2]
  inplane_deg: [-30, 30]
  blending: [none, gaussian, box, motion, poisson]
  min_visib_fract: 0.1
  below_min: redraw
scenes:
  count: 500                        # half the images
  views: 10
  instances: [2, 4]
  distractors: {dir: null, primitives: [2, 5], primitive_size_m: [0.03, 0.1]}
  placement: drop
  room: {size_m: 2.0, height_m: 2.0, texture_tile_m: 0.5, textures_dir: null}
  lights:
    ceiling_intensity: [2.0, 4.0]
    ceiling_color: [0.5, 1.0]
    spots: [1, 1]
    spot_distance_m: [1.0, 1.5]
    spot_elevation_deg: [5, 89]
    spot_intensity: [2.0, 6.0]
    ambient: [0.1, 0.3]
    shadows: true
  cameras:
    distance_m: [0.4, 1.0]
    elevation_deg: [5, 89]
    inplane_deg: [-45, 45]
    min_distance_m: 0.3
  materials: {color_jitter: 0.1, roughness: [0.0, 1.0], metallic: [0.0, 0.2]}
  min_visib_fract: 0.1
train:                              # the same budget in every recipe_*.yaml (the paper's length)
  data: [renders, composites, scenes]
  epochs: 200
  steps_per_epoch: 312
  batch_size: 32
  lr: 0.001
  lr_step_epochs: 20
  input_size: [480, 640]
  val_fraction: 0.0
  seed: 0
output: {dir: out/recipe_mix, shard_size: 10, image_format: jpg}
