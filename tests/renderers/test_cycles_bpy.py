"""What the Blender worker builds in Blender (renderers/cycles_bpy.py), in
Blender's own Python: the camera made of an OpenCV K projects as K does
(checked with Blender's own ``world_to_camera_view``, pixel centres at
i + 0.5 in Blender's frame), the spec's ``cycles:`` fields land in Cycles'
settings, images keep their rows, meshes their triangles and materials their
factors. Needs Blender (marker cycles)."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from pvnet_data.spec.cycles import CyclesSpec

from conftest import REPO

pytestmark = pytest.mark.cycles

SCRIPT = r'''
import json, sys
sys.path.insert(0, sys.argv[1])
import numpy as np
import bpy
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector
import cycles_bpy as B

req = json.loads(sys.stdin.read())
bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
scene.collection.objects.link(cam)
scene.camera = cam
out = {"views": []}
for camera in req["cameras"]:
    B.set_camera(scene, cam, camera)
    bpy.context.view_layer.update()
    out["views"].append([list(world_to_camera_view(scene, cam, Vector(p))) for p in req["points"]])
B.configure_cycles(bpy, scene, req["settings"], "/dev/null/x.exr")
c = scene.cycles
out["cycles"] = {"samples": c.samples, "denoise": c.use_denoising, "max_bounces": c.max_bounces,
                 "diffuse_bounces": c.diffuse_bounces, "glossy_bounces": c.glossy_bounces,
                 "transmission_bounces": c.transmission_bounces, "transparent_max_bounces": c.transparent_max_bounces,
                 "filter_width": c.filter_width, "device": c.device, "threads": scene.render.threads,
                 "threads_mode": scene.render.threads_mode}
pixels = np.array(req["image"], np.uint8)
img = B.image(bpy, "img", pixels)
back = np.array(img.pixels[:], np.float32).reshape(pixels.shape[0], pixels.shape[1], 4)
out["image"] = np.rint(back[..., :3] * 255).astype(int).tolist()
me = B.mesh(bpy, "m", np.array(req["positions"]), np.array(req["indices"]))
out["mesh"] = [[list(me.vertices[i].co) for i in p.vertices] for p in me.polygons]
mat, nodes = B.principled_material(bpy, "mat", {"base_color": [0.2, 0.4, 0.6], "roughness": 0.3, "metallic": 0.7})
out["material"] = [list(nodes["factor"].outputs[0].default_value), nodes["bsdf"].inputs["Roughness"].default_value,
                   nodes["bsdf"].inputs["Metallic"].default_value]
print("RESULT" + json.dumps(out))
'''


def _run(request: dict) -> dict:
    from pvnet_data.renderers.cycles_env import blender_python

    run = subprocess.run([str(blender_python()), "-c", SCRIPT, str(REPO / "renderers")], input=json.dumps(request),
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    line = next(l for l in run.stdout.splitlines() if l.startswith("RESULT"))
    return json.loads(line[len("RESULT"):])


def test_what_cycles_bpy_builds_is_what_it_was_given():
    W, H = 64, 48
    Ks = [[[90.0, 0, 31.5], [0, 90.0, 23.5], [0, 0, 1]],      # centred, fx = fy
          [[96.0, 0, 35.0], [0, 80.0, 20.2], [0, 0, 1]],      # fx > fy, off centre
          [[70.0, 0, 28.0], [0, 84.0, 26.6], [0, 0, 1]]]      # fy > fx
    d = np.array([0.3, -0.6, 0.74])
    d /= np.linalg.norm(d)
    z = -d  # the optical axis, from the camera at 0.5 d towards the origin
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])  # rows: the camera's axes in the world (OpenCV: y down)
    t = -R @ (0.5 * d)
    points = np.random.default_rng(4).uniform(-0.08, 0.08, size=(12, 3))
    settings = CyclesSpec(samples=5, max_bounces=3, diffuse_bounces=2, glossy_bounces=1, transmission_bounces=2,
                          transparent_max_bounces=4, threads=3, filter_width=2.0).model_dump(mode="json")
    image = np.arange(2 * 3 * 3).reshape(2, 3, 3) * 9
    out = _run({"cameras": [{"K": K, "width": W, "height": H, "R": R.tolist(), "t": t.tolist(), "near": 0.01,
                             "far": 10.0} for K in Ks],
                "points": points.tolist(), "settings": settings, "image": image.tolist(),
                "positions": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], "indices": [[0, 1, 2], [0, 2, 3]]})
    for K, view in zip(Ks, out["views"]):
        X = points @ R.T + t
        uv = X @ np.asarray(K).T
        uv = uv[:, :2] / uv[:, 2:]
        seen = np.asarray(view)  # Blender's frame: (0, 0) its bottom-left corner, (1, 1) its top-right
        blender_uv = np.c_[seen[:, 0] * W - 0.5, (1.0 - seen[:, 1]) * H - 0.5]
        np.testing.assert_allclose(blender_uv, uv, atol=1e-3)
        np.testing.assert_allclose(seen[:, 2], X[:, 2], atol=1e-5)
    for name in ("samples", "max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
                 "transparent_max_bounces", "threads"):
        assert out["cycles"][name] == settings[name], name
    assert out["cycles"]["denoise"] is False and out["cycles"]["device"] == "CPU"
    assert out["cycles"]["threads_mode"] == "FIXED" and out["cycles"]["filter_width"] == pytest.approx(2.0)
    assert out["image"] == image[::-1].tolist()  # Blender's rows go bottom up: its first is the image's last
    assert out["mesh"] == [[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 0], [0, 1, 0], [0, 0, 1]]]
    np.testing.assert_allclose(out["material"][0], [0.2, 0.4, 0.6, 1.0], atol=1e-6)
    assert out["material"][1:] == pytest.approx([0.3, 0.7])
