# Recipe (a) of "Which data trains the better model" (benchmarks/recipes.py,
# docs/training.md): the PVNet paper's training data, single-object renders and
# Cut-and-Paste composites, half of each (the paper: 10,000 of each per object;
# here 5,000 + 5,000 = 10,000 images, the size of every recipe of the benchmark).
# At this scale it is the benchmark's --scale gpu; the benchmark's CPU scale
# renders it smaller with --set (its command prints them).
#   pvnet-data render recipes/recipe_renders_composites.yaml
#   pvnet-data train recipes/recipe_renders_composites.yaml --out runs/renders_composites
schema: 1
name: recipe_renders_composites
seed: 11
objects:
  - {id: 1, name: demo_duck, mesh: assets/demo_object.obj, units: m, symmetric: false}
keypoints: {count: 8}
camera:
  width: 640
  height: 480
  K: [[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]]   # LINEMOD's
backgrounds: {dir: null}            # built-in procedural backgrounds (SUN397 in the paper)
renders:
  count: 5000                       # half the images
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
  count: 5000                       # the other half
  instances: [1, 4]
  distractors: {dir: null, count: [0, 2]}
  source: render
  scale: [0.8, 1.2]
  inplane_deg: [-30, 30]
  blending: [none, gaussian, box, motion, poisson]
  min_visib_fract: 0.1
  below_min: redraw
train:                              # the same budget in every recipe_*.yaml (the paper's length)
  epochs: 200
  steps_per_epoch: 312              # 10,000 images / batch 32: the same steps whatever the parts
  batch_size: 32
  lr: 0.001
  lr_step_epochs: 20
  input_size: [480, 640]
  val_fraction: 0.0
  seed: 0
output: {dir: out/recipe_renders_composites, shard_size: 128, image_format: jpg}
