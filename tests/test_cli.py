"""The pvnet-data command as a user runs it (the import boundary: test_architecture.py)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import DEMO_MESH, REPO


def run(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, str(REPO / "cli.py"), *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=600)


@pytest.mark.gl
def test_render_inspect_preview_keypoints(write_spec, tmp_path):
    spec = write_spec(**{"renders.count": 5})
    r = run("render", spec, "--workers", "2", "--gl", "osmesa")
    assert r.returncode == 0, r.stderr
    assert "5/5" in r.stderr  # the progress bar
    out = tmp_path / "out"
    r = run("inspect", out, "--verify")
    assert r.returncode == 0, r.stderr
    assert "5 samples in 2 shards" in r.stdout and "spec hash" in r.stdout and "every shard matches" in r.stdout
    r = run("preview", out / "renders", "--out", tmp_path / "grid.png", "--count", "4", "--zoom")
    assert r.returncode == 0, r.stderr
    import cv2

    grid = cv2.imread(str(tmp_path / "grid.png"))
    assert grid is not None and grid.shape[1] > 600
    # Rerunning the finished job makes nothing and keeps everything.
    r = run("render", spec, "--workers", "1")
    assert r.returncode == 0 and "5/5" in r.stderr


def test_keypoints_command():
    r = run("keypoints", DEMO_MESH, "--count", "4", "--units", "m")
    assert r.returncode == 0, r.stderr
    assert "4 FPS keypoints" in r.stdout and "(centre)" in r.stdout and "diameter 0.1063" in r.stdout
    r = run("keypoints", DEMO_MESH, "--json")
    import json

    info = json.loads(r.stdout)
    assert np.asarray(info["keypoints_3d"]).shape == (9, 3)
    r = run("keypoints", REPO / "nope.ply")
    assert r.returncode == 2 and "nope.ply: mesh file not found" in r.stderr and "Traceback" not in r.stderr


def test_dataset_errors_are_one_line(tmp_path):
    r = run("inspect", tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"{tmp_path}: expected a pvnet-data data set folder" in r.stderr


@pytest.mark.gl
def test_egl_and_osmesa_render_the_same_pixels(tmp_path):
    """Both platforms sample pixel centres single-sampled: identical masks and depth."""
    code = r'''
import sys, numpy as np
sys.path.insert(0, sys.argv[2])
from pvnet_data.renderers import create_renderer
from pvnet_data.assets.models import load_model
from pvnet_data.generation.sampling import pose_from_view
m = load_model(sys.argv[3], "m")
r = create_renderer(sys.argv[1], 1)
r.add_object(1, m.mesh)
K = np.array([[300.0, 0, 160.3], [0, 301.0, 120.7], [0, 0, 1]])
R, t = pose_from_view(np.array([0.3, -0.5, 0.6]), 20, 0.35, m.info.center_3d, K)
out = r.render(1, R, t, K, 320, 240, None)
np.save(sys.argv[4], out.depth)
'''
    for gl in ("osmesa", "egl"):
        r = subprocess.run([sys.executable, "-c", code, gl, str(REPO), str(DEMO_MESH), str(tmp_path / f"{gl}.npy")],
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
    a, b = np.load(tmp_path / "osmesa.npy"), np.load(tmp_path / "egl.npy")
    assert (a > 0).sum() > 1000
    np.testing.assert_array_equal(a > 0, b > 0)
    np.testing.assert_allclose(a, b, atol=1e-6)


@pytest.mark.gl
def test_truncate_command(write_spec, tmp_path):
    spec = write_spec(**{"renders.count": 3})
    assert run("render", spec, "--workers", "1").returncode == 0
    r = run("truncate", tmp_path / "out" / "renders", "--out", tmp_path / "trunc", "--size", "64x64",
            "--visible", "0.4", "0.6", "--workers", "1", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "truncated samples from 3 instances" in r.stdout and "skipped" in r.stdout
    r = run("inspect", tmp_path / "trunc")
    assert r.returncode == 0 and "kind truncated" in r.stdout and "truncation [0.4, 0.6]" in r.stdout
    r = run("truncate", tmp_path / "out", "--out", tmp_path / "t2", "--visible", "0.7", "0.2")
    assert r.returncode == 2 and "--visible: expected two fractions" in r.stderr
    r = run("truncate", tmp_path / "out", "--out", tmp_path / "t3", "--size", "big")
    assert r.returncode == 2 and "WIDTHxHEIGHT" in r.stderr


@pytest.mark.gl
@pytest.mark.slow
def test_import_export_commands(write_spec, tmp_path):
    spec = write_spec(**{"renders.count": 2})
    assert run("render", spec, "--workers", "1").returncode == 0
    r = run("export", tmp_path / "out", "--format", "bop", "--out", tmp_path / "bop", "--split", "test", "--quiet")
    assert r.returncode == 0, r.stderr
    r = run("import", "bop", tmp_path / "bop", "--split", "test", "--out", tmp_path / "real", "--workers", "1",
            "--quiet")
    assert r.returncode == 0, r.stderr
    assert "2 real samples" in r.stdout
    r = run("inspect", tmp_path / "real")
    assert r.returncode == 0 and "kind real" in r.stdout and "imported" in r.stdout
    r = run("export", tmp_path / "real" / "test", "--format", "clean-pvnet", "--out", tmp_path / "cp", "--quiet")
    assert r.returncode == 0, r.stderr
    r = run("import", "bop", tmp_path / "nothing", "--out", tmp_path / "x")
    assert r.returncode == 2 and "no such folder" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.gl
def test_render_says_what_it_did_in_words_a_shell_takes(write_spec, tmp_path):
    """Workers' warnings reach the user as the command's own (with their
    WARNING: prefix), once however many workers meet them; the closing line's
    command can be pasted into a shell; a rerun of a finished data set says it
    made nothing."""
    import cv2

    photos = tmp_path / "photos"
    photos.mkdir()
    rng = np.random.default_rng(0)
    cv2.imwrite(str(photos / "good.jpg"), rng.integers(0, 256, (120, 160, 3), dtype=np.uint8))
    whole = cv2.imencode(".jpg", rng.integers(0, 256, (120, 160, 3), dtype=np.uint8))[1].tobytes()
    (photos / "half.jpg").write_bytes(whole[: len(whole) // 2])  # a copy that stopped half-way
    (photos / "blank.jpg").write_bytes(b"\xff\xd8\xff\xe0" + b"\0" * 20 + b"\xff\xd9")  # looks whole, decodes to nothing
    out = tmp_path / "out dir" / "ü"
    spec = write_spec(**{"renders.count": 12, "backgrounds.dir": str(photos), "output.dir": str(out)})
    r = run("render", spec, "--workers", "2", "--quiet")
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("WARNING: ") == 2, r.stderr
    assert r.stderr.count("half.jpg: a JPEG cut short (no end-of-image marker)") == 1
    assert r.stderr.count("blank.jpg: cannot read this image") == 1  # drawn by both workers, said once
    assert f"inspect it with `pvnet-data inspect '{out}'`" in r.stdout
    from pvnet_data import open_dataset

    assert {s["params"]["background"] for s in open_dataset(out)} == {"good.jpg"}
    r = run("render", spec, "--workers", "1", "--quiet")
    assert r.returncode == 0 and r.stdout.startswith(f"already complete, nothing to make: {out} (12 renders)")


def test_ctrl_c_during_imports_that_swallow_it_still_interrupts(tmp_path, monkeypatch):
    """trimesh imports its optional dependencies inside `except BaseException`:
    a Ctrl-C landing there was swallowed and the command ran on. The command's
    imports hold Ctrl-C back and raise it when they end."""
    import signal

    (tmp_path / "swallows.py").write_text(
        "import os, signal, time\n"
        "try:\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    time.sleep(0.2)\n"
        "except BaseException:\n"
        "    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(REPO))
    import cli

    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with pytest.raises(KeyboardInterrupt):
        cli._import_uninterrupted("swallows")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # put back
    sys.modules.pop("swallows")
    import importlib

    importlib.import_module("swallows")  # a plain import loses it: what the command met before


def test_a_check_after_loading_names_the_set_item_that_caused_it(tmp_path):
    """The scenes' checks run once the spec is loaded; an error about a field
    that --set gave names the --set item, as a validation error does."""
    r = run("render", REPO / "recipes" / "scenes.yaml", "--set", f"output.dir={tmp_path / 'out'}",
            "--set", "scenes.room={size_m: 0.5, height_m: 0.5}", "--set", "scenes.cameras.distance_m=[1.0, 1.5]",
            "--quiet")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "error: --set scenes.cameras.distance_m=[1.0, 1.5]: no camera 1 m or more" in r.stderr, r.stderr
    assert "(it sets scenes.cameras.distance_m of " in r.stderr and not (tmp_path / "out").exists()
