# The look of the PVNet authors' own training renders (pvnet-rendering, Blender
# 2.79 Cycles), with pvnet-data's exact labels: Cycles at 100 samples, 640 x 480,
# two point lamps, a rough glossy surface from the mesh's colours, the background
# photo as the world's environment light, a fixed K (fx = fy = 700, centred).
# What differs from pvnet-rendering is listed in docs/cycles.md. Needs Blender:
# `pvnet-data install-cycles` once, then `pvnet-data render recipes/pvnet_rendering.yaml`
# (about 2 s an image on 2 idle CPU cores, docs/cycles.md; --set cycles.device=OPTIX on an NVIDIA GPU).
# The object is about 20 % darker than pyrender draws it: metallic 1 under the photo's light (docs/cycles.md).
schema: 1
name: pvnet_rendering
seed: 0
objects:
  - {id: 1, name: demo_duck, mesh: assets/demo_object.obj, units: m, symmetric: false}
keypoints: {count: 8}
camera:
  width: 640
  height: 480
  K: [[700, 0, 320], [0, 700, 240], [0, 0, 1]]   # pvnet-rendering's (its principal point at the centre)
backgrounds: {dir: null}            # SUN397 photos here (dir: PATH) as pvnet-rendering; null: procedural
renders:
  renderer: cycles
  count: 100                        # per object (the paper: 10,000)
  viewpoints:
    elevation_deg: [-90, 90]
    azimuth_deg: [0, 360]
    inplane_deg: [-180, 180]
    distance_m: [0.4, 0.9]
    center_jitter_px: 40
  lighting:
    count: [2, 2]                   # two point lamps
    intensity: [0.04, 0.16]         # energy U(0.5, 2) W as candela (W / 4 pi)
    angle_from_camera_deg: [0, 90]  # pvnet-rendering: azimuth U(0, 360), elevation U(0, 40) about the object
    distance_m: [1.0, 2.0]
    ambient: [0.0, 0.0]             # no ambient: the environment lights the object
    color_jitter: 0.0
    environment: 1.0                # the background photo as the world's environment texture
  materials:
    roughness: [0.8, 1.0]           # a glossy BSDF of the mesh's colours, roughness U(0.8, 1)
    metallic: [1.0, 1.0]            # principled metallic 1 = a coloured glossy BSDF
cycles:
  samples: 100
  seed: 0
  denoise: false
  max_bounces: 8
output:
  dir: out/pvnet_rendering
  shard_size: 256
  image_format: jpg
