# The embedded default recipe: a small textured object made by pvnet-data
# itself (recipes/assets/demo_object.obj, written by pvnet_data.synthetic) over
# built-in procedural backgrounds. Runs on a fresh machine with no download.
schema: 1
name: demo
seed: 0
objects:
  - {id: 1, name: demo_duck, mesh: assets/demo_object.obj, units: m, symmetric: false}
keypoints: {count: 8}
camera:
  width: 640
  height: 480
  K: [[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]]   # LINEMOD's
backgrounds: {dir: null}            # null: built-in procedural backgrounds
renders:
  count: 2000                       # per object (the paper: 10,000)
  viewpoints:
    elevation_deg: [-90, 90]
    azimuth_deg: [0, 360]
    inplane_deg: [-180, 180]
    distance_m: [0.4, 0.9]
    center_jitter_px: 40
  lighting:
    count: [1, 2]
    intensity: [2.0, 6.0]
    angle_from_camera_deg: [0, 70]
    distance_m: [1.0, 2.0]
    ambient: [0.15, 0.45]
    color_jitter: 0.1
composites:                         # Cut-and-Paste composites (Dwibedi et al. 2017)
  count: 1000                       # per object (the paper: 10,000)
  instances: [1, 4]                 # annotated instances per image
  distractors: {dir: null, count: [0, 2]}
  source: render                    # fresh renders at random poses
  scale: [0.8, 1.2]
  inplane_deg: [-30, 30]
  blending: [none, gaussian, box, motion, poisson]
  min_visib_fract: 0.1
  below_min: redraw
  # pool: {uses: 8, block: 64}     # paste each rendered instance into 8 composites on average, turned
                                    # to a new place and roll (exact poses, resampled pixels; faster)
train:                              # pvnet-data train recipes/demo.yaml --out runs/demo
  data: [renders, composites]       # parts of output.dir (or paths to data sets)
  val_fraction: 0.05                # held out from the data above, never trained on
  epochs: 5                         # a CPU-sized run (the paper: 200, batch 32, halving every 20)
  batch_size: 8
  steps_per_epoch: 120
  lr: 0.001
  lr_step_epochs: 3
  input_size: [128, 128]            # crops, height and width
  val_samples: 100
  workers: 2
output: {dir: out/demo, shard_size: 128, image_format: jpg}
