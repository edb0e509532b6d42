"""The sample type: what a part returns is what the shard keeps and its reader gives back."""

from __future__ import annotations

import numpy as np
import pytest

from pvnet_data.placed import Placed
from pvnet_data.store.sample import Instance, Sample, SceneCamera
from pvnet_data.store.shards import ShardReader, write_shard


def _instance(flags=True) -> Instance:
    kp = np.array([[3.0, 4.0], [5.5, 6.5]])
    inst = Instance(2, np.eye(3), np.array([0.0, 0.0, 0.5]), np.eye(3), kp, 0.5, 8, 4, [1, 2, 3, 1], [1, 2, 1, 1])
    if flags:
        inst.keypoints_in_image, inst.keypoints_visible = np.array([True, False]), np.array([True, False])
    return inst


def _sample(**kw) -> Sample:
    mask = Placed(np.array([[0, 1], [1, 1]], np.uint16), 1, 2, (6, 8))
    depth = Placed(np.array([[0.0, 0.5], [0.5, 0.5]], np.float32), 1, 2, (6, 8))
    rgb = np.arange(6 * 8 * 3, dtype=np.uint8).reshape(6, 8, 3)
    return Sample(7, "render", rgb, np.eye(3), mask, depth, [_instance(**kw)], {"why": "test"})


def test_a_sample_comes_back_from_its_shard_as_it_was_written(tmp_path):
    made = _sample()
    write_shard(tmp_path / "shard-00000.h5", [made], {"part": "renders", "num_keypoints": 2}, "png")
    reader = ShardReader(tmp_path / "shard-00000.h5")
    got = reader.read_sample(0)
    assert (got.index, got.kind, got.params) == (7, "render", {"why": "test"})
    np.testing.assert_array_equal(got.rgb, made.rgb)
    for key in ("mask", "depth"):
        a, b = getattr(got, key), getattr(made, key)
        assert (a.x, a.y, a.shape) == (b.x, b.y, b.shape) and np.array_equal(a.crop, b.crop)
    for name, value in made.instances[0].as_dict().items():
        np.testing.assert_array_equal(getattr(got.instances[0], name), value, err_msg=name)
    whole = reader.read(0, "renders")
    assert whole["id"] == "renders/000007" and whole["mask"].shape == (6, 8) and whole["mask"][3, 1] == 1
    assert whole["depth"][2, 2] == np.float32(0.5) and whole["depth"][0, 0] == 0


def test_an_instance_without_keypoint_flags_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"samples \[7\]: instances without keypoint flags"):
        write_shard(tmp_path / "shard-00000.h5", [_sample(flags=False)], {"part": "renders", "num_keypoints": 2})
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_the_users_view_holds_every_field():
    view = _sample().as_dict("renders/000007")
    assert list(view) == ["id", "index", "kind", "rgb", "depth", "mask", "K", "instances", "params", "scene_camera"]
    assert set(view["instances"][0]) >= {"obj_id", "R", "t", "K", "keypoints_2d", "visib_fract", "px_count_all",
                                         "px_count_visib", "bbox_obj", "bbox_visib", "keypoints_in_image"}
    assert "keypoints_visible" not in _sample(flags=False).instances[0].as_dict()  # old shards without flags


def _scene_camera() -> SceneCamera:
    """A camera 0.5 m up, looking straight down at the scene's origin, turned 30 degrees about its axis."""
    a = np.radians(30.0)
    R_cam_from_world = np.array([[np.cos(a), np.sin(a), 0.0], [np.sin(a), -np.cos(a), 0.0], [0.0, 0.0, -1.0]])
    return SceneCamera(R_cam_from_world, -R_cam_from_world @ np.array([0.0, 0.0, 0.5]), view_redraws=3)


def test_a_scene_camera_is_kept_in_the_params_under_its_old_keys(tmp_path):
    """A shard keeps the scene camera where it always kept it (the params'
    cam_R_w2c, cam_t_w2c, view_redraws: shards' bytes unchanged) and the
    sample read back has it again, typed."""
    camera = _scene_camera()
    base = _sample()
    made = Sample(base.index, "scene", base.rgb, base.K, base.mask, base.depth, base.instances, {"view": 1},
                  scene_camera=camera)
    assert made.params == {"view": 1, "cam_R_w2c": camera.R_cam_from_world.tolist(),
                           "cam_t_w2c": camera.t_cam_from_world.tolist(), "view_redraws": 3}
    write_shard(tmp_path / "shard-00000.h5", [made], {"part": "scenes", "num_keypoints": 2}, "png")
    reader = ShardReader(tmp_path / "shard-00000.h5")
    assert reader.params() == [made.params]
    got = reader.read_sample(0).scene_camera
    assert np.array_equal(got.R_cam_from_world, camera.R_cam_from_world)
    assert np.array_equal(got.t_cam_from_world, camera.t_cam_from_world) and got.view_redraws == 3
    centre = -got.R_cam_from_world.T @ got.t_cam_from_world  # the camera where it was put
    np.testing.assert_allclose(centre, [0.0, 0.0, 0.5], atol=1e-15)
    assert reader.read(0, "scenes")["scene_camera"].view_redraws == 3


def test_a_sample_without_a_scene_camera_has_none():
    assert _sample().scene_camera is None and _sample().as_dict()["scene_camera"] is None
    imported = SceneCamera.from_params({"cam_R_w2c": np.eye(3).tolist(), "cam_t_w2c": [0.0, 0.0, 1.0]})
    assert imported.view_redraws is None and "view_redraws" not in imported.params()  # a BOP import counts none
