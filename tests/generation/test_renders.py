"""Render samples (pvnet_data.generation.renders), made with the ray-cast
renderer (no OpenGL): each sample's mask is the object's silhouette cast
again at the pose it is annotated with, its keypoints OpenCV's projection of
the model's, its depth the surface's; a sample is the same made alone or
after others; the plan counts renders per object."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pvnet_data.generation.renders import render_context, renders_plan
from pvnet_data.spec import load_spec

from raycast import RaycastFactory, raycast


@pytest.fixture(scope="module")
def context(tmp_path_factory):
    pytest.importorskip("embreex", reason="the ray-cast renderer needs embreex (the test extra)")
    import yaml

    from conftest import tiny_spec_dict

    folder = tmp_path_factory.mktemp("renders")
    (folder / "s.yaml").write_text(yaml.safe_dump(tiny_spec_dict(folder / "out", **{"renders.count": 4})))
    spec = load_spec(folder / "s.yaml")
    return spec, render_context(spec, RaycastFactory())


def test_a_sample_is_its_annotated_pose_seen(context):
    spec, ctx = context
    model = ctx.models[0]
    W, H = spec.camera.width, spec.camera.height
    for i in range(3):
        s = ctx.make_sample(i)
        (inst,) = s.instances
        hit, z = raycast(model.mesh, inst.R, inst.t, inst.K, W, H)
        np.testing.assert_array_equal(s.mask.full() == 1, hit)
        np.testing.assert_allclose(s.depth.full()[hit], z[hit], atol=1e-5)
        rvec, _ = cv2.Rodrigues(inst.R)
        kp, _ = cv2.projectPoints(model.info.keypoints_3d, rvec, inst.t, inst.K, None)
        np.testing.assert_allclose(inst.keypoints_2d, kp[:, 0], atol=1e-6)
        assert inst.px_count_visib == hit.sum() and inst.obj_id == 1 and s.kind == "render" and s.index == i
        assert inst.keypoints_in_image is not None  # flagged, as every part's samples
        np.testing.assert_array_equal(s.K, np.asarray(spec.camera.K))


def test_a_sample_is_the_same_alone_or_after_others(context):
    spec, ctx = context
    after = ctx.make_sample(3)
    alone = render_context(spec, RaycastFactory()).make_sample(3)
    np.testing.assert_array_equal(after.rgb, alone.rgb)
    np.testing.assert_array_equal(after.mask.full(), alone.mask.full())
    assert after.params == alone.params
    assert not np.array_equal(ctx.make_sample(2).rgb, after.rgb)  # and another sample is another image


def test_the_plan_counts_renders_per_object(write_spec):
    from conftest import DEMO_MESH

    two = [{"id": 1, "name": "a", "mesh": str(DEMO_MESH), "units": "m"},
           {"id": 2, "name": "b", "mesh": str(DEMO_MESH), "units": "m"}]
    plan = renders_plan(load_spec(write_spec(objects=two, **{"renders.count": 3, "output.shard_size": 2})))
    assert (plan.name, plan.total, plan.shard_size, plan.meta["per_object"]) == ("renders", 6, 2, 3)
    assert renders_plan(load_spec(write_spec("none.yaml", **{"renders.count": 0, "composites.count": 2}))) is None
