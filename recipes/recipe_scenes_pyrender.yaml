# Recipe (b) of "Which data trains the better model" (benchmarks/recipes.py,
# docs/training.md): physically placed scenes (BOP's training images since
# 2020), rendered with pyrender: the demo object, several instances, dropped by
# physics with distractor primitives into a room of procedural textures, a
# ceiling light and a spot light with shadows; 1,000 scenes of 10 views =
# 10,000 images. recipes/recipe_scenes_cycles.yaml is the same scenes by Cycles.
# At this scale it is the benchmark's --scale gpu; the benchmark's CPU scale
# renders it smaller with --set (its command prints them).
#   pvnet-data render recipes/recipe_scenes_pyrender.yaml
#   pvnet-data train recipes/recipe_scenes_pyrender.yaml --out runs/scenes_pyrender
schema: 1
name: recipe_scenes
seed: 12
objects:
  - {id: 1, name: demo_duck, mesh: assets/demo_object.obj, units: m, symmetric: false}
keypoints: {count: 8}
camera:
  width: 640
  height: 480
  K: [[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]]   # LINEMOD's
backgrounds: {dir: null}            # the room's textures: procedural
renders: {count: 0, renderer: pyrender}
scenes:
  count: 1000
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
  data: [scenes]
  epochs: 200
  steps_per_epoch: 312
  batch_size: 32
  lr: 0.001
  lr_step_epochs: 20
  input_size: [480, 640]
  val_fraction: 0.0
  seed: 0
output: {dir: out/recipe_scenes_pyrender, shard_size: 10, image_format: jpg}
