"""Which training data trains the better PVNet? (issue #32, part 1)

Four recipes (recipes/recipe_*.yaml), the demo object, the same number of
images and the same training budget (steps, batch, input size) for each:

  renders_composites  the paper's: single-object renders and Cut-and-Paste composites, half each
  scenes_pyrender     physically placed scenes, rendered with pyrender
  scenes_cycles       the same scenes (same seed), their colour by Blender Cycles
  mix                 half renders and composites, half scenes (pyrender)

each trained with two seeds, and every model measured on one test set that
none of them resembles (benchmarks/_recipes_testset.py: Cycles-rendered
scenes in rooms of real images, held-out distractor meshes, other lights; its
clean, occluded and truncated subsets): ADD(-S) at 10 % of the diameter, 2D
projection at 5 px, keypoint error, mask IoU (benchmarks/_recipes_measure.py).
Writes OUT/recipes.json (settings, phases with their seconds and load
averages, the test subsets, every figure), OUT/recipes.md (the table) and
OUT/recipes.png (the plot; --figure copies it elsewhere).

    .venv/bin/python benchmarks/recipes.py [--scale cpu|tiny|gpu] [--out /tmp/recipes] [--figure PNG]

--scale cpu (the default) fits a 2-core machine without a GPU (51 minutes
on this project's, shared with other jobs at load average 2.2 to 6.0;
docs/training.md); tiny is the smallest end-to-end run (the test suite's,
about 40 s); gpu is the paper's image size and training length at 10,000
images a recipe (benchmarks/gpu_session.sh, step 7: many hours).
Every step is a pvnet-data command (render, truncate, train) run in this
process, so what is measured is what a user runs.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import _recipes_measure as measure  # noqa: E402
import _recipes_testset as testset  # noqa: E402

__all__ = ["RECIPES", "SCALES", "recipe_overrides", "run_command", "main"]

#: name -> recipe file; the order of the table.
RECIPES = {"renders_composites": "recipe_renders_composites.yaml", "scenes_pyrender": "recipe_scenes_pyrender.yaml",
           "scenes_cycles": "recipe_scenes_cycles.yaml", "mix": "recipe_mix.yaml"}


def _k(W: int, H: int, f: float) -> list:
    return [[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]]


#: size (W, H) and K of every image; images a recipe; views a scene; the training budget
#: (epochs x steps of batch, crops WxH, lr halved every lr_step epochs); seeds; test scenes x views; tiny
#: measures the first 2 images of each test subset only (an untrained model's votes are slow).
#: Below 640x480 the focal length is twice LINEMOD's scaled to the width (a narrower view), so that
#: the recipes' distances keep the object 25 to 60 pixels across.
SCALES = {
    "tiny": {"size": (80, 64), "K": _k(80, 64, 143.1), "images": 8, "views": 4, "epochs": 1, "steps": 2, "batch": 2,
             "input": "48x32", "lr_step": 1, "seeds": (0, 1), "loader_workers": 0, "render_workers": 1,
             "cycles_samples": 4, "cycles_workers": 1, "test_scenes": 1, "test_views": 3, "measure_limit": 2},
    "cpu": {"size": (128, 96), "K": _k(128, 96, 229.0), "images": 240, "views": 10, "epochs": 6, "steps": 30,
            "batch": 8, "input": "80x64", "lr_step": 5, "seeds": (0, 1), "loader_workers": 1, "render_workers": 2,
            "cycles_samples": 16, "cycles_workers": 2, "test_scenes": 8, "test_views": 5},
    "gpu": {"size": (640, 480), "K": [[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]],
            "images": 10000, "views": 10, "epochs": 200, "steps": 312, "batch": 32, "input": "640x480", "lr_step": 20,
            "seeds": (0, 1), "loader_workers": 8, "render_workers": os.cpu_count() or 1, "cycles_samples": 64,
            "cycles_workers": 1, "test_scenes": 50, "test_views": 10},
}


def recipe_overrides(name: str, scale: dict, data: Path, cycles_device: str = "CPU") -> list[str]:
    """The ``--set`` options that render and train recipe ``name`` at ``scale`` into ``data``."""
    W, H = scale["size"]
    n, views = scale["images"], scale["views"]
    sets = {"camera.width": W, "camera.height": H, "camera.K": json.dumps(scale["K"]), "output.dir": str(data),
            "train.lr_step_epochs": scale["lr_step"]}
    if name == "renders_composites":
        sets.update({"renders.count": n // 2, "composites.count": n - n // 2})
    elif name == "mix":
        sets.update({"renders.count": n // 4, "composites.count": n // 2 - n // 4, "scenes.count": n // 2 // views,
                     "scenes.views": views, "output.shard_size": views})
    else:
        sets.update({"scenes.count": n // views, "scenes.views": views, "output.shard_size": views})
    if name == "scenes_cycles":
        sets.update({"cycles.samples": scale["cycles_samples"], "cycles.device": cycles_device})
    return [x for k, v in sets.items() for x in ("--set", f"{k}={v}")]


def run_command(argv: list[str]) -> None:
    """Run one ``pvnet-data`` command in this process; an error names it."""
    from pvnet_data_app import cli

    argv = [str(a) for a in argv]
    print("pvnet-data " + " ".join(argv), flush=True)
    rc = cli.main(argv)
    if rc != 0:
        raise SystemExit(f"recipes.py: `pvnet-data {' '.join(argv)}` failed with exit status {rc}")


def _phase(phases: list, name: str, t0: float) -> None:
    phases.append({"phase": name, "s": round(time.perf_counter() - t0, 2), "load_1min": os.getloadavg()[0]})
    print(f"== {name}: {phases[-1]['s']:.0f} s (load average {phases[-1]['load_1min']:.2f})", flush=True)


def _render_recipes(args, scale: dict, phases: list) -> dict[str, list[str]]:
    """Render every recipe's training data; recipe -> its ``--set`` options."""
    flags = ["--gl", args.gl, "--quiet"] if args.gl else ["--quiet"]
    sets = {}
    for name in args.recipes:
        t0 = time.perf_counter()
        sets[name] = recipe_overrides(name, scale, args.out / "data" / name, args.cycles_device)
        workers = scale["cycles_workers"] if name == "scenes_cycles" else scale["render_workers"]
        run_command(["render", REPO / "recipes" / RECIPES[name], "--workers", workers, *flags, *sets[name]])
        _phase(phases, f"render {name}", t0)
    return sets


def _train(args, scale: dict, name: str, seed: int, sets: list[str]) -> Path:
    """Train recipe ``name`` with ``seed``: its run folder (made afresh)."""
    run = args.out / "runs" / f"{name}_seed{seed}"
    if run.exists():
        if not (run / "settings.json").is_file():
            raise SystemExit(f"recipes.py: {run} is not a run folder this benchmark made; choose another --out")
        shutil.rmtree(run)
    run_command(["train", REPO / "recipes" / RECIPES[name], "--out", run, "--quiet", "--device", args.device,
                 "--epochs", scale["epochs"], "--steps-per-epoch", scale["steps"], "--batch-size", scale["batch"],
                 "--input-size", scale["input"], "--workers", scale["loader_workers"], *sets,
                 "--set", f"train.seed={seed}"])
    return run


def _train_and_measure(args, scale: dict, sets: dict, tests: dict, phases: list) -> dict:
    """Every recipe and seed trained and measured on every test subset:
    ``results[recipe][seed][subset]``."""
    results = {}
    for name in args.recipes:
        for seed in scale["seeds"]:
            t0 = time.perf_counter()
            run = _train(args, scale, name, seed, sets[name])
            _phase(phases, f"train {name} seed {seed}", t0)
            t0 = time.perf_counter()
            figures = {subset: measure.measure_run(run, path, args.device, scale.get("measure_limit"))
                       for subset, path in tests.items()}
            results.setdefault(name, {})[str(seed)] = figures
            _phase(phases, f"measure {name} seed {seed}", t0)
            print("   " + "; ".join(f"{s}: ADD {100 * f['add_s_10']:.0f} %, 2D {100 * f['proj_5px']:.0f} %, "
                                    f"IoU {f['mask_iou']:.2f}" for s, f in figures.items()), flush=True)
    return results


def _write(args, scale: dict, results: dict, tests: dict, phases: list, load_start, t_start: float) -> dict:
    rows = measure.table_rows(results, args.recipes, testset.SUBSETS, scale["seeds"])
    table = measure.markdown_table(rows, scale["seeds"])
    out = {"scale": args.scale, "settings": {**scale, "seeds": list(scale["seeds"])},
           "recipes": {n: f"recipes/{RECIPES[n]}" for n in args.recipes},
           "test_sets": {s: testset.subset_stats(p) for s, p in tests.items()}, "test_seed": testset.TEST_SEED,
           "results": results, "rows": rows, "table": table, "phases": phases,
           "total_s": round(time.perf_counter() - t_start, 1), "load_average_start": load_start,
           "load_average_end": os.getloadavg(), "cpus": os.cpu_count(), "device": args.device,
           "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "commit": _commit()}
    (args.out / "recipes.json").write_text(json.dumps(out, indent=1) + "\n")
    (args.out / "recipes.md").write_text(table + "\n")
    measure.plot(rows, args.recipes, testset.SUBSETS, args.out / "recipes.png")
    if args.figure:
        shutil.copyfile(args.out / "recipes.png", args.figure)
    return out


def _commit() -> str | None:
    import subprocess

    r = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return r.stdout.strip() or None


def _parse(argv) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scale", choices=sorted(SCALES), default="cpu")
    ap.add_argument("--out", type=Path, default=Path("/tmp/recipes"))
    ap.add_argument("--figure", type=Path, default=None, help="also copy the plot here (docs/images/recipes.png)")
    ap.add_argument("--recipes", nargs="+", choices=list(RECIPES), default=list(RECIPES))
    ap.add_argument("--epochs", type=int, default=None, help="train this many epochs instead of the scale's "
                    "(the same budget for every recipe; the scale's steps an epoch)")
    ap.add_argument("--device", default="cpu", help="where to train and measure (cpu, cuda)")
    ap.add_argument("--gl", choices=("osmesa", "egl"), default=None, help="pvnet-data render --gl (default: its own)")
    ap.add_argument("--cycles-device", default="CPU", help="cycles.device of the Cycles recipe (CPU, CUDA, OPTIX)")
    args = ap.parse_args(argv)
    args.out = args.out.resolve()
    return args


def main(argv=None) -> dict:
    args = _parse(argv)
    scale = {**SCALES[args.scale], **({"epochs": args.epochs} if args.epochs else {})}
    args.out.mkdir(parents=True, exist_ok=True)
    load_start, t_start, phases = os.getloadavg(), time.perf_counter(), []
    sets = _render_recipes(args, scale, phases)
    t0 = time.perf_counter()
    test_scale = {**scale, "render_flags": ["--gl", args.gl] if args.gl else [], "cycles_device": args.cycles_device}
    tests = testset.make_test_sets(args.out / "test", test_scale, run_command)
    _phase(phases, "test set (Cycles) and its truncation", t0)
    results = _train_and_measure(args, scale, sets, tests, phases)
    out = _write(args, scale, results, tests, phases, load_start, t_start)
    print(out["table"])
    print(f"wrote {args.out}/recipes.json, recipes.md and recipes.png in {out['total_s']:.0f} s (load average "
          f"{load_start[0]:.2f} at the start, {out['load_average_end'][0]:.2f} at the end)")
    return out


if __name__ == "__main__":
    main()
