"""The Cycles backend (renders.renderer: cycles): the camera is exactly K, the
labels are the geometry's, Cycles' own silhouette of every instance agrees
with them, colours follow pyrender's units, and runs are reproducible and
resumable whatever the number of workers. Tiny images, few samples."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from pvnet_data import open_dataset
from pvnet_data.geometry import look_at_R_cam_from_obj, project_points
from pvnet_data.store.files import file_sha256

from conftest import DEMO_MESH, tiny_spec_dict
from raycast import raycast

pytestmark = [pytest.mark.gl, pytest.mark.cycles]
PVNET_DATA = str(Path(sys.executable).with_name("pvnet-data"))

SETTINGS = dict(samples=4, seed=0, denoise=False, max_bounces=4, diffuse_bounces=2, glossy_bounces=2,
                transmission_bounces=2, transparent_max_bounces=2, threads=2, device="CPU", filter_width=1.5,
                lamp_radius_m=0.05)


@pytest.fixture(scope="module")
def renderers():
    from pvnet_data.renderers import create_renderer

    cycles = create_renderer("osmesa", 1, "cycles", "pbr", SETTINGS)
    plain = create_renderer("osmesa", 1, "pyrender", "pbr")
    yield cycles, plain
    cycles.close()
    plain.close()


def _view(direction, distance, center=np.zeros(3)):
    d = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    R = look_at_R_cam_from_obj(d)
    return R, -R @ (center + d * distance)


def _lighting(environment=None, strength=0.0):
    from pvnet_data.generation.sampling import Lighting, PointLight

    return Lighting((PointLight(np.array([0.2, -0.3, 0.0]), np.ones(3), 3.0),), np.full(3, 0.3),
                    environment, strength)


@pytest.mark.parametrize("K", [[[90.0, 0, 40.3], [0, 90.0, 29.6], [0, 0, 1]],       # fx = fy
                               [[96.0, 0, 35.0], [0, 80.0, 33.2], [0, 0, 1]],       # fx > fy, off centre
                               [[70.0, 0, 44.7], [0, 88.0, 21.9], [0, 0, 1]]])      # fx < fy
def test_cycles_silhouette_of_a_box_is_where_K_puts_it(renderers, K):
    """The camera is exactly K: Cycles' object-index pass of a box equals a ray
    cast through the integer pixel centres (OpenCV), and the box's projected
    corners bound it; half a pixel off would change dozens of pixels."""
    cycles, _ = renderers
    box = trimesh.creation.box(extents=(0.06, 0.04, 0.05))
    box.apply_transform(trimesh.transformations.rotation_matrix(0.4, [1, 2, 3]))
    cycles.add_object(41, box)
    K = np.asarray(K)
    R, t = _view([0.5, -0.4, 0.6], 0.3)
    cycles.render(41, R, t, K, 80, 60, _lighting())
    silhouette = cycles.last_index == 1
    hit, _ = raycast(box, R, t, K, 80, 60)
    assert silhouette.sum() > 200
    assert np.count_nonzero(silhouette != hit) <= 2, "Cycles' camera is not K"
    shifted = raycast(box, R, t, K + np.array([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]]), 80, 60)[0]
    assert np.count_nonzero(silhouette != shifted) > 10  # the check sees a half-pixel error
    corners = project_points(np.asarray(box.vertices), K, R, t)
    ys, xs = np.nonzero(silhouette)
    assert corners[:, 0].min() - 1 <= xs.min() and xs.max() <= corners[:, 0].max() + 1
    assert corners[:, 1].min() - 1 <= ys.min() and ys.max() <= corners[:, 1].max() + 1


def test_labels_are_the_geometry_and_cycles_agrees(renderers):
    """Depth and mask are pyrender's geometry pass, bit for bit; the colour is
    Cycles' and fills exactly the mask; Cycles' own silhouette agrees."""
    cycles, plain = renderers
    mesh = trimesh.load(DEMO_MESH, force="mesh")
    cycles.add_object(1, mesh)
    plain.add_object(1, mesh)
    K = np.array([[120.0, 0, 48.2], [0, 121.0, 35.7], [0, 0, 1]])
    for k, direction in enumerate([[0.3, -0.6, 0.5], [-0.7, 0.1, 0.2], [0.1, 0.2, -0.9]]):
        R, t = _view(direction, 0.35, mesh.bounds.mean(axis=0))
        ours = cycles.render(1, R, t, K, 96, 72, _lighting())
        geometry = plain.render(1, R, t, K, 96, 72, None)
        assert np.array_equal(ours.depth, geometry.depth)
        hit, depth = raycast(mesh, R, t, K, 96, 72)
        assert np.count_nonzero(ours.mask != hit) <= 3
        assert cycles.last_disagreement[0] <= 3, cycles.last_disagreement
        assert ours.rgb[~ours.mask].max() == 0 and ours.rgb[ours.mask].max() > 60


def test_colours_follow_pyrenders_light_units(renderers):
    """The same spec looks alike under both backends: a white diffuse plate under
    one point light and an ambient light, mean brightness within 15 %."""
    cycles, plain = renderers
    plate = trimesh.creation.box(extents=(0.1, 0.1, 0.002))
    plate.visual.vertex_colors = np.tile([255, 255, 255, 255], (len(plate.vertices), 1))
    for r in renderers:
        r.add_object(42, plate)
    K = np.array([[100.0, 0, 32.0], [0, 100.0, 24.0], [0, 0, 1]])
    R, t = _view([0.0, 0.2, 1.0], 0.4)
    a = cycles.render(42, R, t, K, 64, 48, _lighting())
    b = plain.render(42, R, t, K, 64, 48, _lighting())
    inner = a.mask & b.mask
    ratio = a.rgb[inner].astype(float).mean() / b.rgb[inner].astype(float).mean()
    assert 0.85 < ratio < 1.15, ratio


def test_the_environment_image_lights_the_object(renderers):
    cycles, _ = renderers
    mesh = trimesh.load(DEMO_MESH, force="mesh")
    cycles.add_object(1, mesh)
    K = np.array([[120.0, 0, 48.2], [0, 121.0, 35.7], [0, 0, 1]])
    R, t = _view([0.3, -0.6, 0.5], 0.35, mesh.bounds.mean(axis=0))
    red = np.zeros((72, 96, 3), np.uint8)
    red[..., 0] = 255
    plain = cycles.render(1, R, t, K, 96, 72, _lighting())
    lit = cycles.render(1, R, t, K, 96, 72, _lighting(red, 2.0))
    gain = lit.rgb[lit.mask].astype(float).mean(axis=0) - plain.rgb[plain.mask].astype(float).mean(axis=0)
    assert gain[0] > 10 and gain[0] > 3 * max(gain[1], gain[2], 1.0), gain


def test_a_scene_by_cycles_keeps_the_exact_labels(tmp_path):
    """A placed scene: depth and ids from the geometry agree with a ray cast,
    and Cycles' silhouette of every instance with the stored mask."""
    pytest.importorskip("pybullet")
    from pvnet_data.generation.scenes import scene_context
    from pvnet_data.renderers import RendererFactory
    from pvnet_data.spec import parse_spec

    data = tiny_spec_dict(tmp_path / "out", **{"renders.count": 0, "renders.renderer": "cycles"},
                          scenes={"count": 1, "views": 2, "instances": [2, 2],
                                  "distractors": {"dir": None, "primitives": [1, 1]},
                                  "cameras": {"distance_m": [0.4, 0.6]}},
                          cycles={"samples": 2, "max_bounces": 2})
    spec = parse_spec(data)
    ctx = scene_context(spec, RendererFactory.for_spec(spec, "osmesa", 1))
    try:
        for view in range(2):
            sample = ctx.make_sample(view)
            if sample is None:
                continue
            index = ctx.renderer.last_index  # Cycles' object-index pass of this view
            assert len(ctx.renderer.last_disagreement) == 3  # two targets and a distractor, each compared
            for j, wrong in enumerate(ctx.renderer.last_disagreement):
                assert wrong <= 4 + 0.01 * np.count_nonzero(index == j + 1), (j, wrong)
            stored = sample.mask.full() > 0  # the stored masks of the annotated targets lie on Cycles' objects
            assert stored.any() and np.count_nonzero(stored & (index == 0)) <= 4
            assert sample.rgb.shape == (120, 160, 3) and sample.rgb.max() > 0
    finally:
        ctx.renderer.close()


def _history_spec(tmp_path):
    from pvnet_data.spec import parse_spec

    return parse_spec(tiny_spec_dict(tmp_path / "out", **{"renders.count": 0, "renders.renderer": "cycles",
                                                          "camera": {"width": 72, "height": 54,
                                                                     "K": [[64.0, 0, 36.2], [0, 64.3, 27.1],
                                                                           [0, 0, 1]]}},
                                     scenes={"count": 2, "views": 3, "instances": [2, 2],
                                             "distractors": {"dir": None, "primitives": [1, 1]},
                                             "cameras": {"distance_m": [0.4, 0.6]}},
                                     cycles={"samples": 2, "max_bounces": 2, "threads": 1}))


def test_a_render_does_not_depend_on_what_blender_drew_before(tmp_path):
    """Each colour is a function of its request alone: an object render and a
    scene's view come out the same in a fresh Blender process and in one that
    drew other things first (object renders with more lamps and another
    environment, another scene, other views). Cycles' persistent data kept its
    arrays of objects and lights in the order of what it drew before, which
    changed the noise of most pixels (the issue: 1 vs 2 workers, resumed runs)."""
    pytest.importorskip("pybullet")
    from pvnet_data.generation.sampling import Lighting, PointLight
    from pvnet_data.generation.scenes import scene_context
    from pvnet_data.renderers import RendererFactory

    spec = _history_spec(tmp_path)
    mesh = trimesh.load(DEMO_MESH, force="mesh")
    K = np.asarray(spec.camera.K)
    R, t = _view([0.3, -0.6, 0.5], 0.35, mesh.bounds.mean(axis=0))
    rng = np.random.default_rng(3)
    photo = lambda: rng.integers(0, 256, (54, 72, 3), dtype=np.uint8)  # noqa: E731
    light = lambda *p: PointLight(np.array(p, float), np.ones(3), 2.0)  # noqa: E731
    asked = Lighting((light(0.2, -0.3, 0.0), light(-0.3, 0.1, 0.1)), np.full(3, 0.2), photo(), 1.0)
    other = Lighting((light(0.1, 0.3, 0.0), light(0.3, 0.1, 0.2), light(-0.2, -0.2, 0.1)), np.full(3, 0.1),
                     photo(), 2.0)

    def fresh():
        return scene_context(spec, RendererFactory.for_spec(spec, "osmesa", 1))

    first = fresh()  # a fresh Blender: the object render, then (after it) nothing else
    try:
        alone = first.renderer.render(1, R, t, K, 72, 54, asked).rgb
    finally:
        first.renderer.close()
    first = fresh()  # a fresh Blender: view 1 of scene 1 (sample 4) first
    try:
        view = first.make_sample(4).rgb
    finally:
        first.renderer.close()
    busy = fresh()
    try:
        busy.renderer.render(1, R @ _view([0.1, 0.2, 0.9], 1.0)[0], t, K, 72, 54, other)
        busy.make_sample(0)  # another scene
        again = busy.renderer.render(1, R, t, K, 72, 54, asked).rgb
        after = [busy.make_sample(4).rgb]
        busy.make_sample(3)  # another view of the same scene
        after.append(busy.make_sample(4).rgb)
        busy.renderer.render(1, R, t, K, 72, 54, other)  # an object render between two views of one scene
        after.append(busy.make_sample(4).rgb)
    finally:
        busy.renderer.close()
    assert alone.max() > 0 and view.max() > 0
    assert np.array_equal(again, alone), f"{np.count_nonzero(again != alone)} values differ"
    for k, rgb in enumerate(after):
        assert np.array_equal(rgb, view), (k, np.count_nonzero((rgb != view).any(axis=-1)))


def _three_parts_spec(tmp_path: Path, name: str) -> Path:
    """Renders (lit by their background photo too), composites and scenes, in shards of 2: a scene's
    views fall into two shards, so a resumed run may start in the middle of a scene."""
    path = tmp_path / f"{name}.yaml"
    data = tiny_spec_dict(tmp_path / name, **{"renders.count": 4, "renders.renderer": "cycles",
                                               "renders.lighting.environment": 1.0,
                                               "camera": {"width": 64, "height": 48,
                                                          "K": [[57.2, 0, 32.1], [0, 57.4, 24.2], [0, 0, 1]]},
                                               "output.shard_size": 2},
                          composites={"count": 4, "instances": [1, 2], "scale": [0.9, 1.1], "min_visib_fract": 0.0,
                                      "viewpoints": {"distance_m": [0.3, 0.5]}},
                          scenes={"count": THREE_PARTS_SCENES, "views": 3, "instances": [2, 2],
                                  "distractors": {"dir": None, "primitives": [1, 1]},
                                  "cameras": {"distance_m": [0.4, 0.6]}},
                          cycles={"samples": 2, "max_bounces": 2})
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


PARTS = ("renders", "composites", "scenes")
#: Scenes of 3 views in shards of 2: 12 shards, so that a run interrupted once its first scenes shard is
#: there still has most of them to make (with 2 scenes, 3 shards, a quiet machine finished the run before
#: the signal came).
THREE_PARTS_SCENES = 8


def _shards(root: Path) -> dict:
    return {f"{part}/{p.name}": file_sha256(p) for part in PARTS for p in sorted((root / part).glob("shard-*.h5"))}


def _render(spec: Path, *args):
    return subprocess.run([PVNET_DATA, "render", str(spec), "--gl", "osmesa", "--quiet", *args],
                          capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_same_bytes_with_one_and_two_workers_twice_and_after_an_interrupted_run(tmp_path):
    """The issue's test: a spec of renders, composites and scenes gives the same shard bytes with 1 and 2
    workers, and in a second run with 1 worker, interrupted (Ctrl-C, SIGINT) in its scenes and resumed with
    2. Two workers share out the shards by timing, so every such run draws its own order."""
    pytest.importorskip("pybullet")
    runs = {}
    for name, workers in (("one", "1"), ("two", "2")):
        run = _render(_three_parts_spec(tmp_path, name), "--workers", workers)
        assert run.returncode == 0, run.stderr
        runs[name] = _shards(tmp_path / name)
    scene_shards = THREE_PARTS_SCENES * 3 // 2
    assert sorted(runs["one"]) == sorted(f"{p}/shard-{k:05d}.h5" for p in PARTS
                                         for k in range(scene_shards if p == "scenes" else 2))
    assert runs["two"] == runs["one"]

    spec = _three_parts_spec(tmp_path, "interrupted")
    proc = subprocess.Popen([PVNET_DATA, "render", str(spec), "--gl", "osmesa", "--quiet", "--workers", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    end = time.time() + 300
    while not list((tmp_path / "interrupted" / "scenes").glob("shard-*.h5")):
        assert proc.poll() is None and time.time() < end, proc.communicate()
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the whole foreground group
    _, err = proc.communicate(timeout=120)
    assert proc.returncode != 0 and "interrupted" in err, err
    kept = _shards(tmp_path / "interrupted")
    assert 0 < sum(k.startswith("scenes/") for k in kept) < scene_shards, kept
    again = _render(spec, "--workers", "2")
    assert again.returncode == 0, again.stderr
    assert _shards(tmp_path / "interrupted") == runs["one"]
    assert open_dataset(tmp_path / "interrupted").manifest.parts["scenes"].complete


def test_a_cycles_device_blender_cannot_find_stops_before_writing(tmp_path):
    """cycles.device: cuda (any case) where Blender finds no CUDA device: one line naming the field, and
    nothing written."""
    if Path("/dev/nvidia0").exists():
        pytest.skip("this machine has a CUDA device")
    spec = tmp_path / "gpu.yaml"
    spec.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "out", **{"renders.renderer": "cycles"},
                                                  cycles={"device": "cuda"})))
    run = _render(spec)
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip() == (f"pvnet-data render: error: {spec}: cycles.device: CUDA: Blender finds no CUDA "
                                  "device here (it sees: CPU); use cycles.device: CPU, or run on a machine with an "
                                  "NVIDIA GPU and its driver"), run.stderr
    assert not (tmp_path / "out").exists()


def test_a_pbr_room_s_maps_shade_cycles_as_they_shade_pyrender(renderers, tmp_path):
    """A room of a PBR set (tests/pbr_sets.py) by Cycles: the colour map is
    the floor's hue; a smooth roughness map (64 / 255) shows the sun's mirror
    highlight that a rough one (255) spreads, and is read as data (a map of
    128 draws as the constant 0.5 does, not as 0.5 sRGB-decoded, 0.216);
    under the sun alone (the ceiling dark: its glow lights the room in
    Cycles), a metallic map of 255 darkens the rough floor, a flat normal
    map draws as none does, one tilted towards the sun (+u) brightens the floor,
    away (-u) or sideways (+v) darkens it, and a NormalDX map draws as its
    NormalGL twin."""
    import cv2

    from pbr_sets import look_at_floor, normal_rgb, pbr_scene, sun

    cycles, _ = renderers
    K, W, H = np.array([[90.0, 0.0, 47.2], [0.0, 80.0, 36.9], [0.0, 0.0, 1.0]]), 96, 72

    def look(key, lights, **kw):
        image, floor = look_at_floor(cycles, K, W, H, pbr_scene(tmp_path, key, lights, **kw))
        return image, floor, np.median(image[floor], axis=0)

    mirror = [sun(-np.array([0.0, 1.2, 1.0]))]
    smooth, floor, _ = look("smooth", mirror, roughness_value=64)
    rough, _, colour = look("rough", mirror, roughness_value=255)
    hue = cv2.cvtColor(np.uint8([[colour]]), cv2.COLOR_RGB2HSV)[0, 0, 0]
    assert abs(int(hue) - int(cv2.cvtColor(np.uint8([[[200, 60, 40]]]), cv2.COLOR_RGB2HSV)[0, 0, 0])) <= 2, colour
    assert smooth[floor].sum(axis=1).max() > rough[floor].sum(axis=1).max() + 90
    half, _, _ = look("half", mirror, roughness_value=128)
    as_data, _, _ = look("0.5", mirror, roughness=0.5)
    decoded, _, _ = look("0.216", mirror, roughness=0.216)
    near, far = (float(np.abs(half - x)[floor].mean()) for x in (as_data, decoded))
    assert near < 0.5 * far, (near, far)
    side = [sun([-1.0, 0.0, -1.0], intensity=2.0)]
    tilt, dark = (np.sin(np.radians(30.0)), np.cos(np.radians(30.0))), (0.0, 0.0, 0.0)  # the sun alone
    _, _, flat = look("flat", side, roughness_value=255, ceiling=dark, normal=(128, 128, 255))
    _, _, bare = look("bare", side, roughness_value=255, ceiling=dark)
    assert np.abs(flat - bare).max() <= 2, (flat, bare)  # read as data: sRGB-decoded, 128 would tilt it far
    _, _, metal = look("metal", side, roughness_value=255, ceiling=dark, metallic=255)
    assert metal[0] < bare[0] - 30, (metal, bare)  # the metallic map: the rough floor's diffuse light gone
    _, _, plus_u = look("+u", side, roughness_value=255, ceiling=dark, normal=normal_rgb([tilt[0], 0, tilt[1]]))
    _, _, minus_u = look("-u", side, roughness_value=255, ceiling=dark, normal=normal_rgb([-tilt[0], 0, tilt[1]]))
    assert minus_u[0] + 20 < flat[0] < plus_u[0] - 8, (minus_u, flat, plus_u)
    r, g, b = normal_rgb([0, tilt[0], tilt[1]])
    _, _, gl = look("+v", side, roughness_value=255, ceiling=dark, normal=(r, g, b))
    _, _, dx = look("+v dx", side, roughness_value=255, ceiling=dark, normal=(r, 255 - g, b), normal_word="NormalDX")
    assert np.abs(gl - dx).max() <= 2 and gl[0] < flat[0] - 4  # (other keys, other seeds: medians)
