"""Every error in the project's words: command-line numbers are checked with the
spec's own ranges, naming the option, and no command answers with a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import trimesh

PVNET_DATA = str(Path(sys.executable).parent / "pvnet-data")


def _run(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([PVNET_DATA, *map(str, args)], capture_output=True, text=True, cwd=cwd)


@pytest.mark.parametrize("args, says", [
    (["preview", "DS", "--count", "0"], "argument --count: expected an integer from 1 to 1024, got 0"),
    (["preview", "DS", "--count", "-3"], "argument --count: expected an integer from 1 to 1024, got -3"),
    (["preview", "DS", "--columns", "0"], "argument --columns: expected an integer from 1 to 64, got 0"),
    (["keypoints", "m.ply", "--count", "-1"], "argument --count: expected an integer from 1 to 64, got -1"),
    (["keypoints", "m.ply", "--count", "0"], "argument --count: expected an integer from 1 to 64, got 0"),
    (["keypoints", "m.ply", "--count", "100"], "argument --count: expected an integer from 1 to 64, got 100"),
    (["keypoints", "m.ply", "--surface-samples", "5"], "argument --surface-samples: expected an integer from 100"),
    (["truncate", "DS", "--out", "T", "--shard-size", "0"], "argument --shard-size: expected an integer from 1 to"),
    (["truncate", "DS", "--out", "T", "--seed", "x"], "argument --seed: expected an integer, got 'x'"),
    (["render", "s.yaml", "--workers", "0"], "argument --workers: expected an integer >= 1, got 0"),
    (["import", "bop", "B", "--out", "D", "--shard-size", "0"], "argument --shard-size: expected an integer from 1"),
    (["import", "bop", "B", "--out", "D", "--keypoints", "0"], "argument --keypoints: expected an integer from 1"),
    (["import", "bop", "B", "--out", "D", "--keypoints", "100"], "argument --keypoints: expected an integer from 1 to"),
    (["import", "bop", "B", "--out", "D", "--workers", "-2"], "argument --workers: expected an integer >= 1, got -2"),
    (["inspect", "DS", "--quick", "--verify"], "argument --verify: not allowed with argument --quick"),
])
def test_numbers_are_checked_naming_the_option(tmp_path, args, says):
    run = _run(*args, cwd=tmp_path)
    assert run.returncode == 2 and says in run.stderr, run.stderr
    assert "Traceback" not in run.stderr and not any(tmp_path.iterdir())


def test_keypoints_states_its_units_and_doubts_a_huge_diameter(tmp_path):
    box = tmp_path / "box_mm.ply"
    trimesh.creation.box((70.0, 50.0, 40.0)).export(box)
    assert "(default: m;" in _run("keypoints", "--help").stdout
    run = _run("keypoints", box, "--count", "2", "--surface-samples", "500")
    assert run.returncode == 0, run.stderr
    assert "diameter 94.868330 m (read with --units m)" in run.stdout
    assert "warning: a diameter of 94.8683 m is implausible for an object to pose; if the file is in mm, pass " \
           "--units mm" in run.stderr
    run = _run("keypoints", box, "--count", "2", "--surface-samples", "500", "--units", "mm")
    assert run.returncode == 0 and "diameter 0.094868 m (read with --units mm)" in run.stdout
    assert "warning" not in run.stderr


@pytest.mark.parametrize("args, what", [
    (["train", "--out", "RUN"], "training"),
    (["evaluate", "--model", "RUN", "--data", "DS"], "evaluate"),
    (["predict", "--model", "RUN", "a.png", "--K", "500,500,320,240"], "predict"),
])
def test_a_command_that_needs_torch_says_how_to_install_it(tmp_path, args, what):
    # torch made unimportable in this process only: `import torch` raises ImportError.
    code = ("import sys; sys.modules['torch'] = None\n"
            "from pvnet_data_app.cli import main\n"
            f"sys.exit(main({args!r}))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 2, run.stderr
    assert run.stderr.startswith(f"pvnet-data {args[0]}: error: {what} needs torch (import of torch halted"), \
        run.stderr
    assert "install it with `pip install -e '.[train]'` (on a CPU-only machine: pip install torch==2.13.0 first)" \
        in run.stderr and "Traceback" not in run.stderr and len(run.stderr.splitlines()) == 1
    assert not any(tmp_path.iterdir())  # nothing made before the error
