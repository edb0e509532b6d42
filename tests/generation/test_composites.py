"""Cut-and-Paste composites: visible masks, whole silhouettes, keypoints and
intrinsics checked against ray casting; every image distinct; exact cut-outs."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import yaml

from pvnet_data import open_dataset
from pvnet_data import render_dataset
from pvnet_data.assets.models import load_model
from pvnet_data.spec import load_spec
from pvnet_data.generation.sampling import pose_from_view
from pvnet_data.renderers import RendererFactory

from conftest import DEMO_MESH, composite_changes, tiny_spec_dict
from raycast import raycast

FACTORY = RendererFactory("osmesa", 1)

pytestmark = pytest.mark.gl


def composite_spec(tmp, out, **composites):
    path = tmp / f"{out.name}.yaml"
    path.write_text(yaml.safe_dump(tiny_spec_dict(out, **composite_changes(**composites))))
    return load_spec(path)


@pytest.fixture(scope="module")
def composites(make_dataset):
    return open_dataset(make_dataset("comp", **composite_changes()) / "composites")


def _visible_masks_check(ds, in_front):
    """Every instance's mask is its ray-cast silhouette less what ``in_front(k,
    hits, depths)`` says hides it."""
    mesh = load_model(DEMO_MESH, "m").mesh
    checked = 0
    for s in ds:
        H, W = s["mask"].shape
        cast = [raycast(mesh, i["R"], i["t"], i["K"], W, H) for i in s["instances"]]
        hits, depths = [c[0] for c in cast], [np.where(c[0], c[1], np.inf) for c in cast]
        assert len(hits) >= 2 and s["kind"] == "composite"
        for k, inst in enumerate(s["instances"]):
            expected = hits[k] & ~in_front(k, hits, depths)
            got = s["mask"] == k + 1
            assert np.count_nonzero(expected ^ got) <= max(3, 0.01 * expected.sum()), (s["id"], k)
            assert inst["px_count_visib"] == got.sum()
            np.testing.assert_array_equal(inst["K"], s["K"])  # rendered in place: the image's K
            checked += 1
    assert checked >= 24


def test_visible_masks_are_silhouettes_minus_what_is_nearer(composites):
    """By depth (the default for rendered instances): hidden where another instance is nearer."""
    def nearer(k, hits, depths):
        others = [depths[j] for j in range(len(depths)) if j != k]
        return np.min(others, axis=0) < depths[k]

    _visible_masks_check(composites, nearer)


def test_random_order_puts_later_layers_in_front(make_dataset):
    """The paper's random 2D order, as an explicit option: later layers in front whatever their depth."""
    ds = open_dataset(make_dataset("comp-random", **composite_changes(occlusion="random")) / "composites")
    assert ds.manifest.parts["composites"].meta["occlusion"] == "random"

    def later(k, hits, depths):
        return np.any(hits[k + 1:], axis=0) if k + 1 < len(hits) else np.zeros_like(hits[k])

    # Instances are annotated in layer order, back to front.
    _visible_masks_check(ds, later)


@pytest.mark.slow  # ray casts every instance on a canvas nine times the image
def test_whole_silhouette_and_keypoints(composites):
    import cv2

    ds = composites
    mesh = load_model(DEMO_MESH, "m").mesh
    partial = 0
    for s in ds:
        H, W = s["mask"].shape
        for inst in s["instances"]:
            hit, _ = raycast(mesh, inst["R"], inst["t"], inst["K"], 3 * W, 3 * H, -W, -H)
            assert abs(inst["px_count_all"] - hit.sum()) <= max(3, 0.005 * hit.sum())
            assert inst["visib_fract"] == pytest.approx(inst["px_count_visib"] / inst["px_count_all"])
            partial += inst["visib_fract"] < 0.999
            kp3 = ds.objects[inst["obj_id"]]["keypoints_3d"]
            exp, _ = cv2.projectPoints(kp3, cv2.Rodrigues(inst["R"])[0], inst["t"], inst["K"], None)
            np.testing.assert_allclose(inst["keypoints_2d"], exp.reshape(-1, 2), atol=1e-6)
    assert partial > 0  # occluded or cut by the border: the test covers both


def test_no_two_composites_are_the_same(composites):
    ds = composites
    digests = [hashlib.sha256(s["rgb"].tobytes()).hexdigest() for s in ds]
    assert len(set(digests)) == len(digests)
    layouts = {tuple(np.round(np.concatenate([i["t"] for i in s["instances"]]), 9)) for s in ds}
    assert len(layouts) == len(ds)


def test_minimum_visible_fraction_is_held(tmp_path):
    spec = composite_spec(tmp_path, tmp_path / "redraw", count=6, instances=[3, 4], min_visib_fract=0.5,
                          max_redraws=50)
    ds = open_dataset(render_dataset(spec, FACTORY, workers=1, progress=False) / "composites")
    for s in ds:
        assert all(i["visib_fract"] >= 0.5 for i in s["instances"])
        assert not any(layer["dropped"] for layer in s["params"]["layers"])
    spec = composite_spec(tmp_path, tmp_path / "drop", count=6, instances=[3, 4], min_visib_fract=0.9,
                          below_min="drop")
    ds = open_dataset(render_dataset(spec, FACTORY, workers=1, progress=False) / "composites")
    dropped = 0
    for s in ds:
        assert all(i["visib_fract"] >= 0.9 for i in s["instances"])
        dropped += sum(layer["dropped"] for layer in s["params"]["layers"])
        assert s["mask"].max() == len(s["instances"])
    assert dropped > 0


def test_cut_from_a_data_set_keeps_exact_poses(make_dataset, tmp_path):
    """Instances cut from renders, scaled, rolled and moved: (K', R', t') of each
    projects the mesh onto its pixels."""
    src = make_dataset("cut-src", renders={"count": 6, "viewpoints": {"distance_m": [0.3, 0.45]}})
    spec = composite_spec(tmp_path, tmp_path / "cut", count=8, instances=[1, 1], source=str(src / "renders"),
                          scale=[0.7, 1.4], inplane_deg=[-60, 60])
    ds = open_dataset(render_dataset(spec, FACTORY, workers=1, progress=False) / "composites")
    mesh = load_model(DEMO_MESH, "m").mesh
    ious, shifts = [], []
    for s in ds:
        inst = s["instances"][0]
        H, W = s["mask"].shape
        assert not np.allclose(inst["K"], s["K"])  # scaled and moved: its own intrinsics
        hit, _ = raycast(mesh, inst["R"], inst["t"], inst["K"], W, H)
        got = s["mask"] == 1
        if hit.sum() < 100 or inst["visib_fract"] < 0.9:
            continue
        ious.append((hit & got).sum() / (hit | got).sum())
        gy, gx = np.nonzero(hit)
        my, mx = np.nonzero(got)
        shifts.append([mx.mean() - gx.mean(), my.mean() - gy.mean()])
        layer = s["params"]["layers"][0]
        assert layer["source"] == "cut" and layer["from"].startswith("renders/")
    assert len(ious) >= 4
    assert min(ious) > 0.9  # resampled by nearest neighbour: boundary pixels differ
    assert np.abs(np.array(shifts)).max() < 0.6  # but no shift: the pose is exact


def test_same_composites_whatever_the_worker_count(tmp_path):
    spec = composite_spec(tmp_path, tmp_path / "one", count=8)
    one = render_dataset(spec, FACTORY, workers=1, progress=False)
    spec2 = composite_spec(tmp_path, tmp_path / "two", count=8)
    two = render_dataset(spec2, FACTORY, workers=2, progress=False)
    from pvnet_data.store.files import file_sha256

    a = sorted(file_sha256(p) for p in (one / "composites").glob("*.h5"))
    b = sorted(file_sha256(p) for p in (two / "composites").glob("*.h5"))
    assert a == b and len(a) == 2


def test_distractors_occlude_but_are_not_annotated(tmp_path):
    import trimesh

    folder = tmp_path / "distractors" / "sub"
    folder.mkdir(parents=True)
    trimesh.creation.box(extents=[60.0, 40.0, 30.0]).export(folder / "box.ply")  # millimetres
    spec = composite_spec(tmp_path, tmp_path / "dis", count=6, instances=[1, 2],
                          distractors={"dir": str(tmp_path / "distractors"), "units": "mm", "count": [2, 3]})
    ds = open_dataset(render_dataset(spec, FACTORY, workers=1, progress=False) / "composites")
    mesh = load_model(DEMO_MESH, "m").mesh
    box = trimesh.creation.box(extents=[0.06, 0.04, 0.03])
    n_distractors = 0
    for s in ds:
        layers = s["params"]["layers"]
        distractors = [layer for layer in layers if layer["obj_id"] is None]
        n_distractors += len(distractors)
        assert all(not layer["annotated"] for layer in distractors)
        assert len(s["instances"]) == sum(layer["annotated"] for layer in layers)
        assert {i["obj_id"] for i in s["instances"]} <= {1}
        # Every layer's silhouette and depth, distractors included, from its stored pose.
        H, W = s["mask"].shape
        depths, k = [], 0
        for layer in layers:
            if layer["obj_id"] is None:  # the box is centred: its centre is the origin
                d = np.array([np.cos(np.radians(layer["elevation_deg"])) * np.cos(np.radians(layer["azimuth_deg"])),
                              np.cos(np.radians(layer["elevation_deg"])) * np.sin(np.radians(layer["azimuth_deg"])),
                              np.sin(np.radians(layer["elevation_deg"]))])
                R, t = pose_from_view(d, layer["inplane_deg"], layer["distance_m"], np.zeros(3), s["K"],
                                      np.array(layer["center_px"]))
                hit, z = raycast(box, R, t, s["K"], W, H)
            else:
                inst = s["instances"][k]
                hit, z = raycast(mesh, inst["R"], inst["t"], inst["K"], W, H)
                k += 1
            depths.append(np.where(hit, z, np.inf))
        k = 0
        for pos, layer in enumerate(layers):
            if not layer["annotated"]:
                continue
            others = [depths[j] for j in range(len(layers)) if j != pos]
            expected = np.isfinite(depths[pos]) & (depths[pos] <= np.min(others, axis=0))  # the nearest surface
            assert np.count_nonzero(expected ^ (s["mask"] == k + 1)) <= max(3, 0.01 * expected.sum())
            k += 1
    assert n_distractors >= 12


def test_keypoint_flags_in_image_and_visible(composites):
    """In-image from the keypoint's pixel; visible checked another way: a ray cast
    through the keypoint must first hit this instance's mesh at the keypoint
    (not hidden by the object itself), and the pixel must show this instance (not
    hidden by an instance pasted above it)."""
    pytest.importorskip("embreex", reason="ground-truth ray casting needs embreex (the test extra)")
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    ds = composites
    mesh = load_model(DEMO_MESH, "m").mesh
    caster = RayMeshIntersector(mesh)
    agree = total = n_vis = n_hidden = 0
    for s in ds:
        H, W = s["mask"].shape
        for k, inst in enumerate(s["instances"]):
            kp2, ok_in, ok_vis = inst["keypoints_2d"], inst["keypoints_in_image"], inst["keypoints_visible"]
            px = np.floor(kp2 + 0.5).astype(int)
            inside = (px[:, 0] >= 0) & (px[:, 1] >= 0) & (px[:, 0] < W) & (px[:, 1] < H)
            np.testing.assert_array_equal(ok_in, inside)
            assert not ok_vis[-1]  # the centre is inside the object: never seen
            kp3 = ds.objects[inst["obj_id"]]["keypoints_3d"]
            origin = -inst["R"].T @ inst["t"]  # the camera centre in the object frame
            for j in np.nonzero(ok_in[:-1])[0]:
                d = kp3[j] - origin
                loc, _, _ = caster.intersects_location(origin[None], (d / np.linalg.norm(d))[None],
                                                       multiple_hits=False)
                first = np.linalg.norm(loc[0] - origin) if len(loc) else np.inf
                self_visible = first >= np.linalg.norm(d) - 0.002
                expected = self_visible and s["mask"][px[j, 1], px[j, 0]] == k + 1
                agree += int(expected == ok_vis[j])
                total += 1
                n_vis += int(ok_vis[j])
                n_hidden += int(not ok_vis[j])
    assert agree >= 0.95 * total, (agree, total)  # pixel-centre sampling differs at silhouette edges only
    assert n_vis > 20 and n_hidden > 20  # both cases occur


def test_bop_distractors_are_pasted_in_their_colours_and_not_annotated(tmp_path):
    """Distractors from a BOP models folder (tests/tiny_bop.py: a box with
    vertex colours, a textured one): each layer names its BOP object and
    folder, is never annotated, and where it shows (its pose rebuilt from the
    layer's params, ray cast) its pixels have the colours of its PLY's vertices
    or texture, side by side."""
    from tiny_bop import assert_drawn_in_their_colours, box_sides, tally_distractor, write_bop_models

    write_bop_models(tmp_path / "bop" / "models")
    spec = composite_spec(tmp_path, tmp_path / "bopd", count=8, instances=[1, 1], blending=["none"],
                          distractors={"bop_models": "bop/models", "count": [2, 3]})
    ds = open_dataset(render_dataset(spec, FACTORY, workers=1, progress=False) / "composites")
    tally, drawn = {}, []
    for s in ds:
        assert {i["obj_id"] for i in s["instances"]} == {1}
        for layer in s["params"]["layers"]:
            if layer["obj_id"] is not None:
                assert "distractor" not in layer and layer["annotated"]
                continue
            obj_id = layer["distractor"]["obj_id"]
            assert layer["distractor"] == {"bop_models": "bop/models", "obj_id": obj_id} and not layer["annotated"]
            drawn.append(obj_id)
            el, az = np.radians(layer["elevation_deg"]), np.radians(layer["azimuth_deg"])
            d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
            centre = box_sides(obj_id).bounds.mean(axis=0) / 1000  # the box's centre, in metres
            R, t = pose_from_view(d, layer["inplane_deg"], layer["distance_m"], centre, s["K"],
                                  np.array(layer["center_px"]))
            tally_distractor(tally, s, obj_id, R, t)
    assert len(drawn) >= 16 and set(drawn) == {1, 2}
    assert_drawn_in_their_colours(tally)
