# The paper's setting for the 13 LINEMOD objects (PVNet, CVPR 2019): LINEMOD's
# intrinsics, 640x480, 10,000 renders per object over SUN397 photos, views over
# the upper hemisphere, two point lights.
#
# Not shipped: point these paths at your own copies (see docs/recipes.md).
#   recipes/data/lm/models/obj_XXXXXX.ply   BOP's LINEMOD models (lm_models.zip), millimetres
#   recipes/data/SUN397/                    SUN397 photos (any tree of jpg/png)
# e.g. `ln -s /data/bop/lm recipes/data/lm && ln -s /data/SUN397 recipes/data/SUN397`,
# or edit the paths below (they are relative to this file).
schema: 1
name: linemod
seed: 0
objects:
  - {id:  1, name: ape        , mesh: data/lm/models/obj_000001.ply, units: mm, symmetric: false}
  - {id:  2, name: benchvise  , mesh: data/lm/models/obj_000002.ply, units: mm, symmetric: false}
  - {id:  4, name: cam        , mesh: data/lm/models/obj_000004.ply, units: mm, symmetric: false}
  - {id:  5, name: can        , mesh: data/lm/models/obj_000005.ply, units: mm, symmetric: false}
  - {id:  6, name: cat        , mesh: data/lm/models/obj_000006.ply, units: mm, symmetric: false}
  - {id:  8, name: driller    , mesh: data/lm/models/obj_000008.ply, units: mm, symmetric: false}
  - {id:  9, name: duck       , mesh: data/lm/models/obj_000009.ply, units: mm, symmetric: false}
  - {id: 10, name: eggbox     , mesh: data/lm/models/obj_000010.ply, units: mm, symmetric: true }
  - {id: 11, name: glue       , mesh: data/lm/models/obj_000011.ply, units: mm, symmetric: true }
  - {id: 12, name: holepuncher, mesh: data/lm/models/obj_000012.ply, units: mm, symmetric: false}
  - {id: 13, name: iron       , mesh: data/lm/models/obj_000013.ply, units: mm, symmetric: false}
  - {id: 14, name: lamp       , mesh: data/lm/models/obj_000014.ply, units: mm, symmetric: false}
  - {id: 15, name: phone      , mesh: data/lm/models/obj_000015.ply, units: mm, symmetric: false}
keypoints: {count: 8}
camera:
  width: 640
  height: 480
  K: [[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]]
backgrounds: {dir: data/SUN397}
renders:
  count: 10000                        # per object, as in the paper
  viewpoints:
    elevation_deg: [0, 90]            # upper hemisphere
    azimuth_deg: [0, 360]
    inplane_deg: [-180, 180]
    distance_m: [0.5, 1.2]
    center_jitter_px: 60
  lighting:
    count: [2, 2]                     # two point lights
    intensity: [2.0, 6.0]
    angle_from_camera_deg: [0, 70]
    distance_m: [1.0, 2.0]
    ambient: [0.15, 0.45]
    color_jitter: 0.1
composites:                           # Cut-and-Paste, as in the paper: 10,000 per object
  count: 10000
  instances: [1, 4]
  distractors: {dir: null, count: [0, 2]}
  source: render
  scale: [0.8, 1.2]
  inplane_deg: [-30, 30]
  blending: [none, gaussian, box, motion, poisson]
  min_visib_fract: 0.1
  below_min: redraw
  # pool: {uses: 8, block: 64}         # paste each rendered instance into 8 composites on average (faster;
                                       # exact poses, resampled pixels: docs/spec.md)
output: {dir: out/linemod, shard_size: 256, image_format: jpg}
