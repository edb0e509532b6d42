"""The room's texture folders (pvnet_data.assets.texture_sets): a folder of PBR
material sets as cc_textures ships them is read as sets (maps named by their
last word, any case; NormalDX flipped to OpenGL's green), a folder of images
stays Backgrounds, drawn as before; the errors name the spec file and field."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from pvnet_data.assets.backgrounds import Backgrounds
from pvnet_data.assets.texture_sets import TextureSets, draw_room_texture, map_word, room_textures
from pvnet_data.errors import SpecError

from pbr_sets import write_set

FIELD = "scenes.room.textures_dir"
SPEC = Path("/specs/room.yaml")


def test_a_folder_of_sets_is_read_as_sets_and_a_set_is_drawn_whole(tmp_path, caplog):
    write_set(tmp_path, "Bricks051", roughness=64, normal=(150, 128, 240), metallic=10)
    write_set(tmp_path, "Wood002", color=(10, 200, 30), extra=())
    cv2.imwrite(str(tmp_path / "loose.png"), np.zeros((8, 8, 3), np.uint8))  # outside any set: left out, said
    with caplog.at_level("WARNING"):
        sets = room_textures(tmp_path, SPEC, FIELD)
    assert "1 image file(s) outside the 2 material sets are left out (e.g. loose.png)" in caplog.text
    assert isinstance(sets, TextureSets) and [s.name for s in sets.sets] == ["Bricks051", "Wood002"]
    assert sorted(sets.sets[0].maps) == ["color", "metallic", "normal", "roughness"]  # displacement: known, unused
    assert sorted(sets.sets[1].maps) == ["color"]
    drawn = {draw_room_texture(sets, np.random.default_rng(s), 48).name: s for s in range(20)}
    assert sorted(drawn) == ["Bricks051", "Wood002"]  # one integer a scene picks the set
    bricks = draw_room_texture(sets, np.random.default_rng(drawn["Bricks051"]), 48)
    assert bricks.color.shape == (48, 48, 3) and np.array_equal(bricks.color[0, 0], [200, 60, 40])  # RGB
    assert bricks.roughness.shape == (48, 48) and np.all(bricks.roughness == 64) and np.all(bricks.metallic == 10)
    assert np.array_equal(bricks.normal[5, 5], [150, 128, 240])
    assert bricks.params() == {"name": "Bricks051", "kind": "pbr", "normal_convention": "GL", "maps": {
        "color": "Bricks051/Bricks051_2K_Color.png", "roughness": "Bricks051/Bricks051_2K_Roughness.png",
        "normal": "Bricks051/Bricks051_2K_NormalGL.png", "metallic": "Bricks051/Bricks051_2K_Metalness.png"}}
    wood = draw_room_texture(sets, np.random.default_rng(drawn["Wood002"]), 48)
    assert wood.roughness is None and wood.normal is None and wood.metallic is None


def test_map_names_match_without_case_and_a_directx_normal_is_flipped_to_opengl(tmp_path):
    assert [map_word(Path(p)) for p in ("A_2K_BaseColor.JPG", "a_albedo.png", "b_2K-JPG_NormalDX.jpg")] == [
        "basecolor", "albedo", "normaldx"]
    d = tmp_path / "Metal001"
    d.mkdir()
    cv2.imwrite(str(d / "metal001_basecolor.PNG"), np.full((8, 8, 3), 90, np.uint8))
    cv2.imwrite(str(d / "metal001_normaldx.png"), np.full((8, 8, 3), (230, 40, 100), np.uint8))  # BGR: G 40
    sets = room_textures(tmp_path, SPEC, FIELD)
    drawn = draw_room_texture(sets, np.random.default_rng(0), 8)
    assert drawn.params()["normal_convention"] == "DX"
    assert np.array_equal(drawn.normal[0, 0], [100, 255 - 40, 230])  # green flipped: OpenGL's, as GL maps are
    write_set(tmp_path, "Metal001", normal=(100, 215, 230))  # a NormalGL beside it is preferred
    again = draw_room_texture(room_textures(tmp_path, SPEC, FIELD), np.random.default_rng(0), 8)
    assert again.params()["normal_convention"] == "GL" and np.array_equal(again.normal[0, 0], [100, 215, 230])


def test_a_folder_of_images_is_backgrounds_drawn_as_before(tmp_path):
    (tmp_path / "walls").mkdir()
    photo = np.random.default_rng(0).integers(0, 255, (300, 400, 3)).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "walls" / "brick_red.png"), photo)  # not a map word: an image
    textures = room_textures(tmp_path, SPEC, FIELD)
    assert isinstance(textures, Backgrounds)
    image, name = Backgrounds(tmp_path, SPEC, FIELD).sample(np.random.default_rng(5), 64, 64)
    drawn = draw_room_texture(textures, np.random.default_rng(5), 64)
    assert drawn.name == name == "walls/brick_red.png" and np.array_equal(drawn.color, image)
    crop = drawn.params()["crop"]
    assert drawn.params()["kind"] == "image" and crop["of"] == [400, 300]
    scaled = cv2.resize(photo, (max(64, int(np.ceil(400 * crop["scale"]))), max(64, int(np.ceil(300 * crop["scale"])))),
                        interpolation=cv2.INTER_AREA if crop["scale"] < 1 else cv2.INTER_LINEAR)
    np.testing.assert_array_equal(drawn.color, scaled[crop["y0"]:crop["y0"] + 64, crop["x0"]:crop["x0"] + 64, ::-1])


def test_a_set_without_a_colour_map_is_named(tmp_path):
    write_set(tmp_path, "Good001")
    write_set(tmp_path, "Bricks051", color=None, roughness=100, normal=(128, 128, 255))
    with pytest.raises(SpecError) as err:
        room_textures(tmp_path, SPEC, FIELD)
    assert str(err.value).startswith(f"{SPEC}: {FIELD}: the material set Bricks051/ ")
    assert "has no base colour map: expected a jpg or png named *_Color, _BaseColor, _Albedo or _Diffuse" in str(
        err.value) and "Bricks051_2K_Roughness.png" in str(err.value)


def test_a_folder_with_neither_images_nor_sets_is_named(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "readme.txt").write_text("no images")
    with pytest.raises(SpecError, match=rf"^{SPEC}: {FIELD}: expected jpg or png images, or PBR material sets "
                                        rf"\(a subfolder each, with a \*_Color.jpg .*found neither"):
        room_textures(tmp_path, SPEC, FIELD)
    with pytest.raises(SpecError, match=rf"^{SPEC}: {FIELD}: expected a folder .* \(no such folder\)"):
        room_textures(tmp_path / "missing", SPEC, FIELD)


def test_an_unreadable_map_is_named(tmp_path):
    d = write_set(tmp_path, "Bricks051", roughness=64)
    rough = d / "Bricks051_2K_Roughness.png"
    rough.write_bytes(rough.read_bytes()[:-20])  # cut short: no IEND
    with pytest.raises(SpecError, match=rf"^{SPEC}: {FIELD}: Bricks051/Bricks051_2K_Roughness.png, the roughness "
                                        r"map of the material set Bricks051, is a PNG cut short \(no IEND chunk\): "
                                        r"expected a whole jpg or png"):
        room_textures(tmp_path, SPEC, FIELD)
    rough.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64 + b"IEND\xaeB`\x82")  # whole by its ends, but no image
    sets = room_textures(tmp_path, SPEC, FIELD)
    with pytest.raises(SpecError, match=rf"^{SPEC}: {FIELD}: Bricks051/Bricks051_2K_Roughness.png, the roughness "
                                        r"map of the material set Bricks051, does not decode"):
        draw_room_texture(sets, np.random.default_rng(0), 16)


def test_the_spec_hash_follows_the_maps_and_the_spec_names_its_file(tmp_path):
    from pvnet_data.generation.scenes import scene_textures
    from pvnet_data.spec import load_spec

    from conftest import tiny_spec_dict

    write_set(tmp_path / "tex", "Bricks051", roughness=64)
    spec = tiny_spec_dict(tmp_path / "out", **{"renders.count": 0})
    spec["scenes"] = {"count": 1, "room": {"textures_dir": "tex"}}
    (tmp_path / "spec.yaml").write_text(yaml.safe_dump(spec))
    textures = scene_textures(load_spec(tmp_path / "spec.yaml"))
    digest = textures.digest()
    cv2.imwrite(str(tmp_path / "tex" / "Bricks051" / "Bricks051_2K_NormalGL.png"), np.full((64, 64, 3), 128, np.uint8))
    assert isinstance(textures, TextureSets) and scene_textures(load_spec(tmp_path / "spec.yaml")).digest() != digest
    (tmp_path / "tex" / "Bricks051" / "Bricks051_2K_Color.png").unlink()
    with pytest.raises(SpecError, match=rf"^{tmp_path / 'spec.yaml'}: {FIELD}: the material set Bricks051/"):
        scene_textures(load_spec(tmp_path / "spec.yaml"))
