"""Instance pools for composites: turning the camera about its centre checked
against ray-plane intersection and ray casting; reuse, and samples that do not
depend on the order of work."""

from __future__ import annotations

import numpy as np
import pytest

from pvnet_data import open_dataset
from pvnet_data.generation.instance_pool import extend_edges, turn_camera
from pvnet_data.placed import Placed
from pvnet_data.geometry import rotation_about_axis

from conftest import DEMO_MESH
from raycast import raycast

K = np.array([[300.0, 0.0, 161.3], [0.0, 310.0, 118.7], [0.0, 0.0, 1.0]])


def _disc_tile(x0, y0, size, centre, radius, z):
    """A tile holding a disc of constant depth ``z`` (a plane facing the camera)."""
    vv, uu = np.mgrid[y0:y0 + size, x0:x0 + size].astype(np.float64)
    inside = (uu - centre[0]) ** 2 + (vv - centre[1]) ** 2 <= radius ** 2
    depth = np.where(inside, z, 0.0).astype(np.float32)
    rgb = np.zeros((size, size, 3), np.uint8)
    rgb[inside] = (200, 40, 90)
    return extend_edges(rgb, inside), depth


def _source_points(R_turn, us, vs):
    """Where the rays of new pixels (us, vs) were in the old image, by turning the
    rays back (not by the homography the code uses)."""
    rays = np.stack([(us - K[0, 2]) / K[0, 0], (vs - K[1, 2]) / K[1, 1], np.ones_like(us)], axis=-1)
    old = rays @ R_turn  # rows: R_turn^T @ ray
    return K[0, 0] * old[..., 0] / old[..., 2] + K[0, 2], K[1, 1] * old[..., 1] / old[..., 2] + K[1, 2], old[..., 2]


@pytest.mark.parametrize("axis,angle", [([0.2, 1.0, 0.1], 12.0), ([1.0, -0.3, 0.4], 9.0), ([0, 0, 1], 140.0)])
def test_turned_plane_against_ray_plane_intersection(axis, angle):
    """A disc on the plane z = 0.5 m: after turning, each pixel's depth is where
    its ray meets that plane (exact up to float32), the silhouette holds every
    pixel whose ray meets the disc 1 px inside its rim and none 1 px outside,
    and the colour is the disc's own, even at the rim (no dark fringe: the
    ring around it carries its colour, extend_edges)."""
    centre, radius, z = (150.0, 110.0), 30.0, 0.5
    rgb, depth = _disc_tile(100, 60, 96, centre, radius, z)
    R_turn = rotation_about_axis(np.asarray(axis, float) / np.linalg.norm(axis), np.radians(angle))
    W, H = 320, 240
    out = turn_camera(Placed(rgb, 100, 60), Placed(depth, 100, 60), K, R_turn, W, H)
    assert out is not None
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    su, sv, rz = _source_points(R_turn, uu, vv)
    expected_z = z / rz  # the ray (new frame) meets the old plane z = 0.5 at depth z / rz along the new axis
    got_z = np.zeros((H, W), np.float32)
    out.depth.draw_into(got_z, 0, 0)
    on = got_z > 0
    r = np.hypot(su - centre[0], sv - centre[1])
    assert np.all(on[r < radius - 1.0]) and not np.any(on[r > radius + 1.0])
    assert on.sum() > 1000
    np.testing.assert_allclose(got_z[on], expected_z[on], rtol=2e-6)
    colour = np.zeros((H, W, 3), np.uint8)
    out.rgb.draw_into(colour, 0, 0)
    assert np.all(colour[on] == (200, 40, 90)) and not np.any(colour[~on])
    assert out.px_count_all == on.sum()  # wholly inside this image


def test_whole_silhouette_counts_what_leaves_the_image():
    """Turned towards the image's left border, part of the disc leaves the image:
    the placed crops stop at the border, px_count_all and bbox_obj do not."""
    centre, radius = (150.0, 110.0), 30.0
    rgb, depth = _disc_tile(100, 60, 96, centre, radius, 0.5)
    R_turn = rotation_about_axis(np.array([0.0, 1.0, 0.0]), np.radians(-28.0))  # moves the image to the left
    out = turn_camera(Placed(rgb, 100, 60), Placed(depth, 100, 60), K, R_turn, 320, 240)
    vv, uu = np.mgrid[-300:540, -300:620].astype(np.float64)  # room for all of it, left of the image too
    su, sv, _ = _source_points(R_turn, uu, vv)
    r = np.hypot(su - centre[0], sv - centre[1])
    assert out.x == 0 and uu[r <= radius + 1].min() <= out.bbox_obj[0] <= uu[r <= radius - 1].min() < 0
    assert np.count_nonzero(r < radius - 1) <= out.px_count_all <= np.count_nonzero(r < radius + 1)
    inside = (uu >= 0) & (vv >= 0) & (uu < 320) & (vv < 240)
    assert np.count_nonzero(out.visible) <= np.count_nonzero(inside & (r < radius + 1)) < out.px_count_all


def test_turning_behind_or_grazing_is_refused():
    """Behind the camera, or within a few degrees of grazing (where the image
    would stretch without bound): None, so that the instance is rendered afresh."""
    rgb, depth = _disc_tile(100, 60, 96, (150.0, 110.0), 30.0, 0.5)
    for angle in (100.0, 89.9, 86.0):
        R_turn = rotation_about_axis(np.array([0.0, 1.0, 0.0]), np.radians(angle))
        assert turn_camera(Placed(rgb, 100, 60), Placed(depth, 100, 60), K, R_turn, 320, 240) is None, angle


def test_turned_slanted_plane_depth_within_a_pixel_of_sampling():
    """A slanted plane: each turned pixel's depth is the exact ray-plane depth at
    a point within a pixel of it (nearest-neighbour sampling), so its error is
    bounded by how much the exact depth changes over one pixel there."""
    n, d = np.array([0.3, -0.2, 1.0]), 0.5  # the plane n . X = d, old camera frame
    x0, y0, size = 100, 60, 96
    vv, uu = np.mgrid[y0:y0 + size, x0:x0 + size].astype(np.float64)
    rays = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], axis=-1)
    inside = (uu - 150) ** 2 + (vv - 110) ** 2 <= 30 ** 2
    depth = np.where(inside, d / (rays @ n), 0.0).astype(np.float32)
    rgb = extend_edges(np.where(inside[..., None], np.uint8(128), np.zeros(3, np.uint8)).astype(np.uint8), inside)
    R_turn = rotation_about_axis(np.array([0.3, 1.0, -0.2]) / np.linalg.norm([0.3, 1.0, -0.2]), np.radians(11.0))
    out = turn_camera(Placed(rgb, x0, y0), Placed(depth, x0, y0), K, R_turn, 320, 240)
    got = np.zeros((240, 320), np.float32)
    out.depth.draw_into(got, 0, 0)
    vv, uu = np.mgrid[0:240, 0:320].astype(np.float64)
    new_rays = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], axis=-1)
    n_new = R_turn @ n  # the plane in the new frame: (R n) . X' = d
    exact = d / (new_rays @ n_new)
    step = np.maximum(np.abs(np.gradient(exact, axis=0)), np.abs(np.gradient(exact, axis=1)))
    on = got > 0
    assert on.sum() > 2000
    err = np.abs(got[on] - exact[on])
    assert np.all(err <= 1.5 * step[on] + 1e-6)
    assert np.median(err) > 0  # really sampled, not exact: the bound is what is tested


def test_entry_counts_follow_the_expected_draws():
    """ceil(E / uses) per object and block: E counts the heads of the block's
    composites that are the object's, plus its share of the other instances."""
    from types import SimpleNamespace as NS

    from pvnet_data.generation.instance_pool import InstancePool

    comp = NS(count=10, instances=(2, 4), pool=NS(uses=2, block=8), distractors=NS(count=(0, 3)))
    models = [NS(info=NS(obj_id=1)), NS(info=NS(obj_id=2))]
    box = NS(info=NS(obj_id=10**6))
    pool = InstancePool(NS(composites=comp), None, models, [box])
    # Block 1 holds composites 8..15: heads 8, 9 of object 1 and 10..15 of object 2; 2 other instances each on
    # average, shared by the two objects: 8 each.
    assert pool.entry_count(1, models[0]) == int(np.ceil((2 + 8) / 2))
    assert pool.entry_count(1, models[1]) == int(np.ceil((6 + 8) / 2))
    # The last block holds composites 16..19 only, all of object 2.
    assert pool.entry_count(2, models[0]) == int(np.ceil((0 + 4) / 2))
    assert pool.entry_count(2, models[1]) == int(np.ceil((4 + 4) / 2))
    assert pool.entry_count(0, box) == int(np.ceil(8 * 1.5 / 2))


# --- composites from a pool (OpenGL) ----------------------------------------------

POOL_CHANGES = {"camera": {"width": 200, "height": 150, "K": [[180.0, 0, 100.2], [0, 181.0, 74.6], [0, 0, 1]]},
                "renders.count": 0,
                "composites": {"count": 16, "instances": [2, 4], "scale": [0.9, 1.1], "min_visib_fract": 0.0,
                               "viewpoints": {"distance_m": [0.3, 0.5]}, "pool": {"uses": 4, "block": 16}}}


@pytest.fixture(scope="module")
def pooled(make_dataset):
    return open_dataset(make_dataset("pooled", **POOL_CHANGES) / "composites")


def _boundary_band(mask, px=1):
    """Pixels within ``px`` of the mask's rim."""
    import cv2

    m = mask.astype(np.uint8)
    kernel = np.ones((2 * px + 1, 2 * px + 1), np.uint8)
    return (cv2.dilate(m, kernel) - cv2.erode(m, kernel)) > 0


@pytest.mark.gl
def test_pooled_instances_match_ray_casting(pooled):
    """Every pooled instance's visible mask is its ray-cast silhouette less what
    is nearer, up to resampling: pixels on a silhouette's rim (its own or an
    occluder's), or where two instances overlap and their surfaces are within
    5 mm or 2 px of a rim (where surfaces turn away, half a pixel is
    millimetres of depth); its depth is that of the ray-cast surface away from
    rims; the entries were used again."""
    import cv2

    from pvnet_data.assets.models import load_model

    mesh = load_model(DEMO_MESH, "m").mesh
    checked, entries, draws, depth_err = 0, set(), 0, []
    for s in pooled:
        H, W = s["mask"].shape
        # Cast 2 px beyond the image, so that rims just outside it count as rims.
        wide = [raycast(mesh, i["R"], i["t"], i["K"], W + 4, H + 4, -2, -2) for i in s["instances"]]
        cast = [(hit[2:-2, 2:-2], z[2:-2, 2:-2]) for hit, z in wide]
        near = [np.where(c[0], c[1], np.inf) for c in cast]
        rims = np.any([_boundary_band(hit)[2:-2, 2:-2] for hit, _ in wide], axis=0)
        near_rims = np.any([_boundary_band(hit, 2)[2:-2, 2:-2] for hit, _ in wide], axis=0)
        for k, inst in enumerate(s["instances"]):
            others = [near[j] for j in range(len(near)) if j != k]
            closest = np.min(others, axis=0) if others else np.full((H, W), np.inf)
            expected = cast[k][0] & ~(closest < near[k])
            with np.errstate(invalid="ignore"):
                contested = np.isfinite(closest) & cast[k][0] & ((np.abs(closest - near[k]) < 5e-3) | near_rims)
            got = s["mask"] == k + 1
            assert not np.any((expected ^ got) & ~rims & ~contested), (s["id"], k)
            if expected.sum() > 150:
                assert np.count_nonzero(expected & got) / np.count_nonzero(expected | got) > 0.85, (s["id"], k)
            both = expected & got & ~near_rims
            depth_err.append(np.abs(s["depth"][both] - cast[k][1][both]))
            np.testing.assert_array_equal(inst["K"], s["K"])
            exp, _ = cv2.projectPoints(pooled.objects[1]["keypoints_3d"], cv2.Rodrigues(inst["R"])[0], inst["t"],
                                       inst["K"], None)
            np.testing.assert_allclose(inst["keypoints_2d"], exp.reshape(-1, 2), atol=1e-6)
            checked += 1
        for layer in s["params"]["layers"]:
            assert layer["source"] == "pool"
            entries.add(tuple(layer["entry"]))
            draws += 1
    err = np.concatenate(depth_err)
    assert np.median(err) < 5e-4 and np.quantile(err, 0.95) < 3e-3  # metres: half a pixel of surface slope
    assert checked >= 30
    assert len(entries) < draws  # entries pasted more than once


@pytest.mark.gl
@pytest.mark.slow  # ray casts every instance on a canvas nine times the image
def test_pooled_whole_silhouette(pooled):
    from pvnet_data.assets.models import load_model

    mesh = load_model(DEMO_MESH, "m").mesh
    for s in pooled:
        H, W = s["mask"].shape
        for inst in s["instances"]:
            hit, _ = raycast(mesh, inst["R"], inst["t"], inst["K"], 3 * W, 3 * H, -W, -H)
            rim = _boundary_band(hit).sum()
            assert abs(inst["px_count_all"] - hit.sum()) <= max(3, 0.5 * rim)


@pytest.mark.gl
def test_pooled_samples_do_not_depend_on_the_order_of_work(tmp_path):
    """Two fresh workers making composites (with pooled distractors) in
    different orders, one in index order, the other jumping between blocks
    (blocks of 2: each kept block evicted and its entries rendered again), give
    the same bytes; the first renders fewer instances than it pastes."""
    import trimesh
    import yaml

    from pvnet_data.generation.composites import composite_context
    from pvnet_data.renderers import RendererFactory
    from pvnet_data.spec import load_spec

    from conftest import tiny_spec_dict

    (tmp_path / "distractors").mkdir()
    trimesh.creation.box(extents=[0.05, 0.04, 0.03]).export(tmp_path / "distractors" / "box.ply")
    changes = {**POOL_CHANGES, "composites": {**POOL_CHANGES["composites"], "pool": {"uses": 4, "block": 2},
                                              "distractors": {"dir": str(tmp_path / "distractors"), "count": [1, 2]}}}
    path = tmp_path / "pool.yaml"
    path.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "out", **changes)))
    spec = load_spec(path)
    factory = RendererFactory("osmesa", 1)
    a = composite_context(spec, factory)
    renders = []
    inner = a.renderer.render
    a.renderer.render = lambda *args: renders.append(1) or inner(*args)
    forward = [a.make_sample(i) for i in range(8)]
    b = composite_context(spec, factory)
    jumping = [0, 2, 4, 1, 6, 3, 5, 7]  # blocks 0, 1, 2, 0 (evicted by 2: rendered again), 3, 1, 2, 3
    made = {i: b.make_sample(i) for i in jumping}
    for i, x in enumerate(forward):
        y = made[i]
        np.testing.assert_array_equal(x.rgb, y.rgb)
        for key in ("mask", "depth"):
            np.testing.assert_array_equal(getattr(x, key).full(), getattr(y, key).full())
        assert x.params == y.params
    assert {layer["entry"][0] for s in forward for layer in s.params["layers"]} == {0, 1, 2, 3}
    layers = [layer for s in forward for layer in s.params["layers"]]
    assert any(layer["obj_id"] is None and layer["source"] == "pool" for layer in layers)  # distractors too
    assert len(renders) < len(layers)


def test_pool_needs_rendered_instances(tmp_path):
    import yaml

    from pvnet_data.errors import SpecError
    from pvnet_data.spec import load_spec

    from conftest import tiny_spec_dict

    changes = dict(POOL_CHANGES)
    changes["composites"] = {**POOL_CHANGES["composites"], "source": "elsewhere"}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "out", **changes)))
    with pytest.raises(SpecError, match="pool: needs rendered instances"):
        load_spec(path)
    changes["composites"] = {**POOL_CHANGES["composites"], "pool": {"uses": 0}}
    path.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "out", **changes)))
    with pytest.raises(SpecError, match="composites.pool.uses"):
        load_spec(path)


def test_a_spec_without_a_pool_keeps_its_hash(tmp_path):
    """The saved spec holds the option, unset; the hash leaves it out then (so
    data sets made before it existed keep their spec hash: tests/spec/test_hashing.py); set,
    it is recorded."""
    import yaml

    from pvnet_data.spec import load_spec

    from conftest import tiny_spec_dict

    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "out", **{"composites": {"count": 2}})))
    assert load_spec(path).to_dict()["composites"]["pool"] is None
    path.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "out", **POOL_CHANGES)))
    assert load_spec(path).to_dict()["composites"]["pool"] == {"uses": 4, "block": 16}


def test_only_freshly_rendered_masks_count_as_whole_silhouettes():
    """A wholly visible instance's stored mask stands for its whole silhouette
    only where our renderer drew it at that pose: renders and fresh-render
    composites, not cut, imported or pooled (resampled) instances."""
    from types import SimpleNamespace as NS

    from pvnet_data.generation.truncation import exact_mask_parts

    parts = {"renders": NS(kind="render", meta={}),
             "composites": NS(kind="composite", meta={"source": "render", "occlusion": "depth"}),
             "pooled": NS(kind="composite", meta={"source": "render", "pool": {"uses": 8, "block": 64}}),
             "cut": NS(kind="composite", meta={"source": "out/demo/renders"}),
             "train": NS(kind="real", meta={"layout": "bop"})}
    assert exact_mask_parts(NS(manifest=NS(parts=parts))) == {
        "renders": True, "composites": True, "pooled": False, "cut": False, "train": False}


@pytest.mark.parametrize("axis,angle", [([0.2, 1.0, 0.1], 12.0), ([1.0, -0.3, 0.4], 25.0)])
def test_turn_with_the_entrys_extent_is_the_turn_without(axis, angle):
    """A pool entry hands turn_camera its silhouette's extent once worked out;
    the turn is the same to the byte as the one that finds it (a disc cut off
    by the tile's edge too, whose extent touches the crop's border)."""
    from pvnet_data.geometry import pixel_extent
    R_turn = rotation_about_axis(np.asarray(axis, float) / np.linalg.norm(axis), np.radians(angle))
    for centre in ((150.0, 110.0), (102.0, 70.0)):
        rgb, depth = _disc_tile(100, 60, 96, centre, 30.0, 0.5)
        args = (Placed(rgb, 100, 60), Placed(depth, 100, 60), K, R_turn, 320, 240)
        a = turn_camera(*args)
        b = turn_camera(*args, extent=tuple(pixel_extent(depth > 0)))
        assert a is not None and (a.px_count_all, a.bbox_obj) == (b.px_count_all, b.bbox_obj)
        for pa, pb in ((a.rgb, b.rgb), (a.depth, b.depth), (a.silhouette, b.silhouette)):
            assert (pa.x, pa.y) == (pb.x, pb.y) and np.array_equal(pa.crop, pb.crop)
