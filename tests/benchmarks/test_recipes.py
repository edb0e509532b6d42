"""benchmarks/recipes.py ("Which data trains the better model", issue #32): the
recipes hold the same number of images at every scale, and the smallest scale
runs end to end: every recipe renders, trains with both seeds and is measured
on every subset of a held-out test set, with figures in range."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

from conftest import REPO

SCRIPT = REPO / "benchmarks" / "recipes.py"


def _load(name: str):
    sys.path.insert(0, str(REPO / "benchmarks"))
    spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _sets(options: list[str]) -> dict:
    return dict(options[k + 1].split("=", 1) for k in range(0, len(options), 2))


@pytest.mark.parametrize("scale", ["tiny", "cpu", "gpu"])
def test_every_recipe_has_the_same_images_and_budget(scale, tmp_path):
    recipes = _load("recipes")
    s = recipes.SCALES[scale]
    counts = {}
    for name, file in recipes.RECIPES.items():
        sets = _sets(recipes.recipe_overrides(name, s, tmp_path))
        spec = yaml.safe_load((REPO / "recipes" / file).read_text())
        renders = int(sets.get("renders.count", spec["renders"]["count"]))
        composites = int(sets.get("composites.count", spec.get("composites", {}).get("count", 0)))
        scenes = int(sets.get("scenes.count", 0)) * int(sets.get("scenes.views", 1))
        counts[name] = renders + composites + scenes
        assert sets["camera.width"] == str(s["size"][0]) and sets["output.dir"] == str(tmp_path)
    assert set(counts.values()) == {s["images"]}, counts
    if scale == "gpu":  # the recipe files themselves are the GPU scale: 10,000 images, the same train section
        trains = [yaml.safe_load((REPO / "recipes" / f).read_text())["train"] for f in recipes.RECIPES.values()]
        budgets = {json.dumps({k: t[k] for k in ("epochs", "steps_per_epoch", "batch_size", "input_size", "seed")})
                   for t in trains}
        assert len(budgets) == 1, budgets


def _finite_in(value, lo, hi) -> bool:
    return value is not None and math.isfinite(value) and lo <= value <= hi



#: the end-to-end run needs everything: pyrender, pybullet, Blender's environment and torch
END_TO_END = (pytest.mark.slow, pytest.mark.torch, pytest.mark.gl, pytest.mark.physics, pytest.mark.cycles)


def end_to_end(test):
    for mark in END_TO_END:
        test = mark(test)
    return test


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The output folder of ``recipes.py --scale tiny`` (about a minute on two cores), made once."""
    out = tmp_path_factory.mktemp("recipes") / "out"
    run = subprocess.run([sys.executable, str(SCRIPT), "--scale", "tiny", "--out", str(out)], cwd=out.parent,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return out


@end_to_end
def test_the_smallest_scale_trains_and_measures_every_recipe(tiny_run):
    import torch

    out = tiny_run
    result = json.loads((out / "recipes.json").read_text())
    recipes, seeds, subsets = list(_load("recipes").RECIPES), ["0", "1"], ["clean", "occluded", "truncated"]
    assert [(r["recipe"], r["subset"]) for r in result["rows"]] == [(n, s) for n in recipes for s in subsets]
    table = (out / "recipes.md").read_text()
    for name in recipes:
        for seed in seeds:
            run = out / "runs" / f"{name}_seed{seed}"
            rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
            assert all(math.isfinite(r["loss"]) for r in rows if r["kind"] == "train"), name
            ckpt = torch.load(run / "checkpoint.pt", weights_only=True)
            assert ckpt["step"] == 2 and ckpt["epoch"] == 0, (name, seed)  # the same budget: 1 epoch of 2 steps
            assert json.loads((run / "settings.json").read_text())["train"]["seed"] == int(seed)
            for subset in subsets:
                f = result["results"][name][seed][subset]
                assert f["images"] >= 1 and f["instances"] >= 1, (name, seed, subset, f)
                for key in ("add_s_10", "proj_5px", "mask_iou"):
                    assert _finite_in(f[key], 0, 1), (name, seed, subset, key, f)
                assert (f["kp_err_px"] is None) == (f["kp_instances"] == 0), f
                assert f["kp_err_px"] is None or _finite_in(f["kp_err_px"], 0, 1e4), f
        assert sum(f"| {name} | {s} |" in table for s in subsets) == 3, table
    assert (out / "recipes.png").stat().st_size > 10_000


@end_to_end
def test_the_test_set_is_held_out_occluded_and_truncated(tiny_run):
    """The tiny run's test set: made from assets under the output folder that
    no recipe names, occluded instances down to 30 % visible, truncated windows
    keeping 40 to 60 % of each object."""
    from pvnet_data import open_dataset

    out = tiny_run
    occluded = yaml.safe_load((out / "test" / "occluded.yaml").read_text())["scenes"]
    assert occluded["distractors"]["dir"].startswith(str(out / "test" / "assets"))
    assert occluded["room"]["textures_dir"].startswith(str(out / "test" / "assets"))
    assert occluded["min_visib_fract"] == 0.3 and occluded["distractors"]["count"][0] >= 3
    for file in _load("recipes").RECIPES.values():
        spec = yaml.safe_load((REPO / "recipes" / file).read_text())
        scenes = spec.get("scenes") or {}
        assert (scenes.get("room") or {}).get("textures_dir") is None and spec["backgrounds"]["dir"] is None
        assert (scenes.get("distractors") or {}).get("dir") is None
        assert ((spec.get("composites") or {}).get("distractors") or {}).get("dir") is None
    stats = json.loads((out / "recipes.json").read_text())["test_sets"]
    assert stats["occluded"]["visib_fract_min"] >= 0.3 - 1e-9
    truncated = open_dataset(out / "test" / "truncated")
    fractions = [truncated[i]["params"]["in_window_fract"] for i in range(len(truncated))]
    assert len(fractions) >= 1 and np.all((np.asarray(fractions) > 0.39) & (np.asarray(fractions) < 0.61))
