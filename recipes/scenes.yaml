# Physically placed scenes (BOP's training images since 2020, after BlenderProc's
# bop_challenge scripts): the demo object, several instances of it, dropped by
# physics (pybullet) with distractor primitives into a textured 2 x 2 m room,
# a ceiling light and a spot light with shadows, random materials, many views
# per scene. 100 views in 40 s on a 2-core AMD EPYC without a GPU (shared with other
# jobs, load average 1 to 2): pvnet-data render recipes/scenes.yaml
schema: 1
name: scenes
seed: 0
objects:
  - {id: 1, name: demo_duck, mesh: assets/demo_object.obj, units: m, symmetric: false}
keypoints: {count: 8}
camera:
  width: 640
  height: 480
  K: [[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]]   # LINEMOD's
backgrounds: {dir: null}            # the room's texture: these photos, or procedural ones (null)
renders: {count: 0}                 # no single-object renders in this recipe
scenes:
  count: 10                         # scenes (BOP's LINEMOD: 2,000 scenes x 25 views)
  views: 10                         # camera views per scene, each a sample
  instances: [3, 5]                 # instances of each object per scene
  distractors: {dir: null, primitives: [3, 6], primitive_size_m: [0.03, 0.1]}
  placement: drop                   # dropped by physics; `upright`: stood on a stable face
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
    distance_m: [0.35, 1.0]
    elevation_deg: [5, 89]
    inplane_deg: [-45, 45]
    min_distance_m: 0.3
  materials: {color_jitter: 0.1, roughness: [0.0, 1.0], metallic: [0.0, 0.2]}
  min_visib_fract: 0.1              # targets showing less of themselves are not annotated (BOP: all)
train:
  data: [scenes]
  epochs: 5
  batch_size: 8
  steps_per_epoch: 120
  input_size: [128, 128]
output: {dir: out/scenes, shard_size: 10, image_format: jpg}
