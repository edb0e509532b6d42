"""BOP-webdataset two ways, in one run, on one data set: our direct export
against our BOP export followed by bop_toolkit's two converters; then
bop_toolkit judges the direct export against what its converters made
(benchmarks/bop_webdataset_judge.py).

    .venv/bin/python benchmarks/webdataset_export.py DATASET --work DIR \\
        --judge-python /tmp/judge_bopwds/bin/python --bop-toolkit /tmp/bop_toolkit [--workers 2] [--maxcount 1000]

Each step is timed whole, as a user runs it (its process's start included):

1. ``pvnet-data export DATASET --format bop-webdataset --workers N``;
2. ``pvnet-data export DATASET --format bop`` (one process, its image writer's threads),
   ``convert_scenewise_to_imagewise --nprocs N`` (without --nprocs it fails:
   it calls convert_scene_to_imagewise without its third argument), and
   ``convert_imagewise_to_webdataset --shuffle --seed 0 --nprocs N``.

Prints one JSON line: the times, the ratio, the machine, the judge's counts.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _timed(cmd: list[str], env: dict | None = None) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("dataset")
    p.add_argument("--work", required=True, type=Path)
    p.add_argument("--judge-python", required=True)
    p.add_argument("--bop-toolkit", required=True)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--maxcount", type=int, default=1000)
    p.add_argument("--gl", default="osmesa")
    args = p.parse_args()
    cli = str(Path(sys.executable).with_name("pvnet-data"))
    work = args.work
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    env = {**os.environ, "PYTHONPATH": args.bop_toolkit}
    n = str(args.workers)
    load_before = os.getloadavg()
    direct = _timed([cli, "export", args.dataset, "--format", "bop-webdataset", "--out", str(work / "direct"),
                     "--maxcount", str(args.maxcount), "--seed", "0", "--workers", n, "--gl", args.gl, "--quiet"])
    bop = _timed([cli, "export", args.dataset, "--format", "bop", "--out", str(work / "bop"), "--gl", args.gl,
                  "--quiet"])
    imagewise = _timed([args.judge_python, "-m", "bop_toolkit_lib.dataset.convert_scenewise_to_imagewise",
                        "--input", str(work / "bop" / "train"), "--output", str(work / "imagewise"), "--nprocs", n],
                       env)
    webdataset = _timed([args.judge_python, "-m", "bop_toolkit_lib.dataset.convert_imagewise_to_webdataset",
                         "--input", str(work / "imagewise"), "--output", str(work / "converted"),
                         "--maxcount", str(args.maxcount), "--shuffle", "--seed", "0", "--nprocs", n], env)
    load_after = os.getloadavg()
    judged = subprocess.run([args.judge_python, str(REPO / "benchmarks" / "bop_webdataset_judge.py"),
                             str(work / "direct"), str(work / "converted")], env=env, capture_output=True, text=True)
    images = len(json.loads((work / "direct" / "key_to_shard.json").read_text()))
    commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    result = {"images": images, "workers": args.workers, "direct_s": round(direct, 1),
              "bop_export_s": round(bop, 1), "to_imagewise_s": round(imagewise, 1),
              "to_webdataset_s": round(webdataset, 1),
              "speedup": round((bop + imagewise + webdataset) / direct, 2),
              "machine": f"{os.cpu_count()} CPUs, {_cpu()}", "load_before": [round(v, 1) for v in load_before],
              "load_after": [round(v, 1) for v in load_after], "commit": commit,
              "judge": json.loads(judged.stdout) if judged.stdout.strip() else judged.stderr[-2000:]}
    print(json.dumps(result))
    return judged.returncode


if __name__ == "__main__":
    sys.exit(main())
