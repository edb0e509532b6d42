"""Issue 28's long run of dropped scenes, by hand: does every scene come to rest,
how many placements are drawn again, how fast, the same bytes whatever the
workers, and the workers' memory over the run.

    .venv/bin/python benchmarks/scenes_settle.py [--scenes 1000] [--workers 1,2] [--size 160x120]
        [--primitives 0,0] [--instances 1,2] [--seed 3] [--shard-size 25] [--gl osmesa] [--json FILE]

The spec is the issue's reproducer: two bumpy, nearly round convex objects (an
icosphere of 4.5 cm radius, subdivisions 4, its vertices moved radially by
N(0, 3 %), and a copy squashed by (1, 0.75, 0.6); the meshes of
``tests/generation/test_physics.py``), 1-2 instances of each, no primitives
(``--primitives 1,2`` adds the issue's first case's distractors), the default
2 m room, ``placement: drop``, one view per scene at 160x120, seed 3, shadows
on. Before the fix such a run stopped at scene 88 ("the 3 objects were still
moving after 4800 physics steps").

For each ``--workers`` count, ``pvnet_data.render_dataset`` makes the whole
data set in a fresh folder, as ``pvnet-data render`` does (local process
pool); meanwhile a thread reads every 0.5 s the resident memory (``VmRSS``)
of each process this one started (the fork server's workers) and how many
scenes have been written. Printed: scenes per second; the scenes at rest
(every stored view's ``at_rest``), physics steps (median, 99th percentile,
largest), placements drawn again (``placement_attempts`` - 1, summed over
scenes), views skipped; whether the shards' checksums are the same for
every worker count; each worker's memory at the start and end of the run,
the median of its readings in each quarter of the run, and its growth per
scene (a least-squares line through its readings once a fifth of the scenes
were written, when the first shards have warmed it up; a single step of the
allocator's high-water mark weighs on it, the quarters' medians show a trend).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "generation"))


def machine() -> dict:
    info = {"nproc": len(os.sched_getaffinity(0)), "python": platform.python_version(),
            "platform": platform.platform(), "load_avg_start": os.getloadavg()}
    models = [ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
              if ln.startswith("model name")]
    info["cpu_model"] = models[0] if models else "unknown"
    return info


def _workers_of(root: int) -> list[int]:
    """The processes below ``root``'s children: the fork server's workers (the
    server itself, a child, is left out), or ``root`` itself when it has none
    (one worker may run in this process)."""
    parents = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            parents[int(d)] = int(stat.rsplit(")", 1)[1].split()[1])
    children = [p for p, pp in parents.items() if pp == root]
    out, frontier = [], children
    while frontier:
        kids = [p for p, pp in parents.items() if pp in frontier]
        out.extend(kids)
        frontier = kids
    return out


def _rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


class MemoryWatch(threading.Thread):
    """Every ``period`` s: (scenes written, {pid: RSS KiB}) of this process's descendants."""

    def __init__(self, folder: Path, views: int, shard_size: int, period: float = 0.5):
        super().__init__(daemon=True)
        self.folder, self.per_shard, self.period = folder, shard_size // views, period
        self.rows: list[tuple[int, dict]] = []
        self.stop = threading.Event()

    def run(self):
        me = os.getpid()
        while not self.stop.is_set():
            done = len(list(self.folder.glob("scenes/shard-*.h5"))) * self.per_shard if self.folder.is_dir() else 0
            pids = [me, *_workers_of(me)]
            self.rows.append((done, {p: r for p in pids if (r := _rss_kib(p)) is not None}))
            self.stop.wait(self.period)


def _slope_kib(points: list[tuple[int, int]]) -> float:
    if len(points) < 2 or len({x for x, _ in points}) < 2:
        return float("nan")
    mx = statistics.fmean(x for x, _ in points)
    my = statistics.fmean(y for _, y in points)
    return sum((x - mx) * (y - my) for x, y in points) / sum((x - mx) ** 2 for x, _ in points)


def write_spec(tmp: Path, args, out: Path) -> Path:
    import yaml

    from test_physics import bumpy_meshes

    objects = []
    for k, (mesh, name) in enumerate(zip(bumpy_meshes(), ("bumpy", "squashed"))):
        mesh.export(tmp / f"{name}.ply")
        # Relative to the spec file: the spec hash (in every shard) holds the path as written, so
        # that separate runs, each in a temporary folder of its own, make the same bytes.
        objects.append({"id": k + 1, "name": name, "mesh": f"{name}.ply", "units": "m"})
    w, h = args.size
    f = 572.4114 * w / 640
    spec = {"schema": 1, "name": "scenes_settle", "seed": args.seed, "objects": objects, "keypoints": {"count": 8},
            "camera": {"width": w, "height": h, "K": [[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]]},
            "backgrounds": {"dir": None}, "renders": {"count": 0},
            "scenes": {"count": args.scenes, "views": 1, "instances": list(args.instances),
                       "distractors": {"primitives": list(args.primitives)}, "placement": "drop"},
            "output": {"dir": str(out), "shard_size": args.shard_size, "image_format": "png"}}
    path = tmp / f"{out.name}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def one_run(tmp: Path, args, workers: int) -> dict:
    from pvnet_data import open_dataset, render_dataset
    from pvnet_data.renderers import RendererFactory
    from pvnet_data.spec import load_spec

    out = tmp / f"w{workers}"
    spec = load_spec(write_spec(tmp, args, out))
    watch = MemoryWatch(out, 1, args.shard_size)
    watch.start()
    t0 = time.perf_counter()
    render_dataset(spec, RendererFactory.for_spec(spec, args.gl, 1, workers=workers), workers=workers,
                   progress=False)
    seconds = time.perf_counter() - t0
    watch.stop.set()
    watch.join()
    manifest = json.loads((out / "dataset.json").read_text())["parts"]["scenes"]
    ds = open_dataset(out)
    params = [ds[i]["params"] for i in range(len(ds))]
    scenes = {p["scene"]: p for p in params}
    steps = sorted(p["physics_steps"] for p in scenes.values())
    # Workers: the fork server's children seen while scenes were written whose memory is a renderer's
    # (> 100 MiB; a resource tracker is not), else this process (one worker may run here).
    series: dict[int, list[tuple[int, int]]] = {}
    for done, rss in watch.rows:
        for pid, kib in rss.items():
            series.setdefault(pid, []).append((done, kib))
    workers_mem = []
    me = os.getpid()
    if any(pid != me and max(k for _, k in pts) >= 100 * 1024 for pid, pts in series.items()):
        series.pop(me, None)
    for pid, pts in series.items():
        if max(k for _, k in pts) < 100 * 1024:
            continue
        late = [(d, k) for d, k in pts if d >= args.scenes // 5]
        quarter = lambda q: [k / 1024 for d, k in pts if q * args.scenes / 4 <= d < (q + 1) * args.scenes / 4]  # noqa: E731
        workers_mem.append({"pid": pid, "in_process": pid == me, "first_mib": pts[0][1] / 1024, "last_mib": pts[-1][1] / 1024,
                            "max_mib": max(k for _, k in pts) / 1024, "readings": len(pts),
                            "slope_kib_per_scene": _slope_kib(late) * max(1, workers),
                            "median_mib_by_quarter": [statistics.median(quarter(q)) if quarter(q) else None
                                                      for q in range(4)],
                            "series": pts[::max(1, len(pts) // 200)]})
    return {"workers": workers, "seconds": seconds, "scenes_per_s": args.scenes / seconds,
            "views_stored": len(params), "skipped": manifest.get("skipped"),
            "scenes_stored": len(scenes), "all_at_rest": all(p["at_rest"] for p in params),
            "steps_median": statistics.median(steps), "steps_p99": steps[int(0.99 * (len(steps) - 1))],
            "steps_max": steps[-1], "placements_again": sum(p["placement_attempts"] - 1 for p in scenes.values()),
            "scenes_placed_again": sum(p["placement_attempts"] > 1 for p in scenes.values()),
            "view_redraws": sum(p["view_redraws"] for p in params),
            "shards": [s["sha256"] for s in manifest["shards"]], "worker_memory": workers_mem}


def main(argv=None) -> int:
    pair = lambda t: tuple(int(v) for v in t.split(","))  # noqa: E731
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=1000)
    ap.add_argument("--workers", type=pair, default=(1, 2))
    ap.add_argument("--size", type=lambda t: tuple(int(v) for v in t.lower().split("x")), default=(160, 120))
    ap.add_argument("--primitives", type=pair, default=(0, 0))
    ap.add_argument("--instances", type=pair, default=(1, 2))
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--shard-size", type=int, default=25)
    ap.add_argument("--gl", default="osmesa")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    info = {"machine": machine(), "args": {k: v for k, v in vars(args).items() if k != "json"}, "runs": []}
    with tempfile.TemporaryDirectory(prefix="scenes-settle-") as tmp:
        for workers in args.workers:
            print(f"{args.scenes} scenes, {workers} worker(s) ...", file=sys.stderr, flush=True)
            run = one_run(Path(tmp), args, workers)
            info["runs"].append(run)
            mem = "; ".join(f"worker {m['pid']}: {m['first_mib']:.0f} -> {m['last_mib']:.0f} MiB (max "
                            f"{m['max_mib']:.0f}; medians by quarter of the run "
                            f"{', '.join(f'{v:.0f}' for v in m['median_mib_by_quarter'] if v is not None)}), "
                            f"{m['slope_kib_per_scene']:+.2f} KiB a scene" for m in run["worker_memory"])
            print(f"  {run['seconds']:.0f} s, {run['scenes_per_s']:.2f} scenes/s; {run['scenes_stored']} scenes "
                  f"stored, all at rest: {run['all_at_rest']}; physics steps median {run['steps_median']}, p99 "
                  f"{run['steps_p99']}, max {run['steps_max']}; placements drawn again {run['placements_again']} "
                  f"(in {run['scenes_placed_again']} scenes); views skipped {run['skipped']}, redrawn "
                  f"{run['view_redraws']}\n  memory: {mem}", file=sys.stderr, flush=True)
    same = len({tuple(r["shards"]) for r in info["runs"]}) == 1
    info["machine"]["load_avg_end"] = os.getloadavg()
    info["same_shards"] = same
    print(f"same shards for workers {', '.join(map(str, args.workers))}: {same}", file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps(info, indent=1))
    return 0 if same and all(r["all_at_rest"] for r in info["runs"]) else 1


if __name__ == "__main__":
    sys.exit(main())
