"""Training time of two trees of pvnet-data, in lock-step in one run
(``benchmarks/train_throughput.py --against TREE``).

Each tree trains in its own process with ``PYTHONPATH`` set to it (both use
this interpreter's torch), as ``benchmarks/learns.py`` trains: its data set
(200 renders of the demo object at 64x80, made once, by this tree), its
settings (batch 8, one loader worker, mild augmentation), ``train()`` for the
first chunk of epochs and ``resume()`` for each further one, no progress bars.

The two processes take turns: each stops at its gates (the start of a
``train()``/``resume()`` call, the start of each step, the end) and goes on
only when told, and this process tells them A, B, A, B, ... So the k-th
piece of work of A and of B (a call's set-up up to its first step: checks,
data sets, model, checkpoint, the loader's first batch; a step and what
follows it up to the next one: the hooks, the wait for the batch) run one
after the other, never together, and a machine loaded by others slows both
alike; their ratio is taken piece by piece. The pieces are timed inside
each process (only while it holds the turn); each step's own time
(``Trainer.run_step``: targets, forward, backward, optimizer) and its loss
are recorded, so the two trees' loss curves are compared too (the same seeds
must give the same losses).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["worker", "compare", "make_learns_data", "piece_ratios"]

HERE = Path(__file__).resolve()


class _Gate:
    """The worker's side of the turns: at each gate the piece since the last
    one is recorded, and the worker waits for its next turn (a line on stdin)."""

    def __init__(self, record: dict):
        self.record, self.kind, self.t0 = record, None, None

    def __call__(self, kind: str) -> None:
        if self.kind is not None:
            self.record["pieces"].append([self.kind, time.perf_counter() - self.t0])
        print("GATE", flush=True)
        if sys.stdin.readline().strip() != "go":
            raise SystemExit("lock-step: the driver stopped")
        self.kind, self.t0 = kind, time.perf_counter()


def _instrument(record: dict, gate: _Gate) -> None:
    """Wrap the trainer's step (the same wrapper on either tree: the class and
    method names are theirs): a gate before each, its own time and loss."""
    from pvnet_data.pvnet import trainer as trainer_mod

    Trainer = trainer_mod.Trainer
    step = Trainer.run_step

    def run_step(self, batch):
        gate("step")
        record["wait_s"].append(self.data_wait)
        t0, c0 = time.perf_counter(), time.process_time()
        step(self, batch)
        record["step_s"].append(time.perf_counter() - t0)
        record["step_cpu_s"].append(time.process_time() - c0)  # all this process's threads
        record["losses"].append(self.last["loss"])

    Trainer.run_step = run_step


def _learns(tree: Path, gate: _Gate, argv: list[str]) -> None:
    """``tree``'s benchmarks/learns.py, run whole with ``argv``, a gate before
    each of its phases: each render, train() or resume() call, measure()."""
    import pvnet_data
    import pvnet_data.pvnet.train as train_mod

    sys.path.insert(0, str(tree / "benchmarks"))
    import learns

    def gated(name, fn):
        def call(*a, **k):
            gate(name)
            return fn(*a, **k)
        return call

    pvnet_data.render_dataset = gated("render", pvnet_data.render_dataset)
    train_mod.train = gated("set-up", train_mod.train)
    train_mod.resume = gated("resume set-up", train_mod.resume)
    learns.measure = gated("measure", learns.measure)
    sys.argv = ["learns.py", *argv]
    learns.main()


def worker(args) -> None:
    """One tree's run, in this process, in turns; prints one RESULT line."""
    t0 = time.perf_counter()
    import torch

    import pvnet_data
    from pvnet_data.pvnet.train import resume, train
    from pvnet_data.spec import AugmentSpec, TrainSpec

    tree = Path(pvnet_data.__file__).parents[1]
    record = {"tree": str(tree), "import_s": time.perf_counter() - t0,
              "threads": torch.get_num_threads(), "pieces": [], "step_s": [], "step_cpu_s": [], "wait_s": [],
              "losses": []}
    gate = _Gate(record)
    _instrument(record, gate)
    if args.learns is not None:
        _learns(tree, gate, args.learns.split() + ["--out", args.out])
        _finish(record, gate)
        return
    hw = tuple(int(v) for v in args.size.split("x"))
    spec = TrainSpec(epochs=args.epochs, batch_size=args.batch_size, lr=1e-3, lr_step_epochs=30, input_size=hw,
                     val_every=10 ** 6, val_samples=24, val_pose_samples=0, log_every=10, workers=args.workers,
                     steps_per_epoch=args.steps_per_epoch,
                     augment=AugmentSpec(crop_scale=(0.9, 1.1), rotate_p=0.5, rotate_deg=(-15, 15)))
    run = Path(args.out)
    for c in range(args.chunks):
        gate("set-up" if c == 0 else "resume set-up")
        if c == 0:
            train(spec, [Path(args.data)], [], run, device="cpu", progress=False)
        else:
            resume(run, {"epochs": args.epochs * (c + 1)}, device="cpu", progress=False)
    _finish(record, gate)


def _finish(record: dict, gate: _Gate) -> None:
    """The last gate, the CPU times, the RESULT line."""
    gate("end")
    for who, what in (("self", resource.RUSAGE_SELF), ("loader", resource.RUSAGE_CHILDREN)):
        use = resource.getrusage(what)  # CPU seconds: this process's, and its loader workers' (joined)
        record[f"cpu_{who}_s"] = use.ru_utime + use.ru_stime
    print("RESULT " + json.dumps(record), flush=True)


def make_learns_data(root: Path, hw) -> Path:
    """learns.py's training renders (200, seed 0) under ``root``, made once."""
    sys.path.insert(0, str(HERE.parent))
    from learns import make_spec
    from renderers import RendererFactory

    from pvnet_data import render_dataset

    part = root / "train" / "renders"
    if not part.is_dir():
        render_dataset(make_spec(root / "train", 200, 0, hw), RendererFactory("osmesa", 1), workers=1,
                       progress=False, overwrite=True)
    return part


def _start(tree: Path, data: Path, out: Path, log: Path, args) -> subprocess.Popen:
    """``tree``'s worker process, waiting at its first gate."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, str(HERE), "worker", "--data", str(data), "--out", str(out), "--size", args.size,
           "--epochs", str(args.epochs), "--chunks", str(args.chunks), "--batch-size", str(args.batch_size),
           "--workers", str(args.workers)] + \
        (["--steps-per-epoch", str(args.steps_per_epoch)] if args.steps_per_epoch else []) + \
        ([f"--learns={args.learns}"] if args.learns is not None else [])
    return subprocess.Popen(cmd, env={**os.environ, "PYTHONPATH": str(tree)}, cwd="/tmp", text=True, bufsize=1,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=open(log, "w"))


def _until_gate(proc: subprocess.Popen, name: str, log: Path) -> str | None:
    """Read ``proc``'s lines up to its next gate (None) or its result (the JSON)."""
    for line in proc.stdout:
        if line.startswith("GATE"):
            return None
        if line.startswith("RESULT "):
            return line[7:]
    raise SystemExit(f"{name}: the run failed ({proc.wait()}):\n{log.read_text()[-3000:]}")


def lock_step(trees: dict, data: Path, work: Path, args) -> dict:
    """Both trees' runs, in turns A, B, A, B ...; returns their records."""
    logs = {k: work / f"run_{k}.log" for k in trees}
    procs = {k: _start(t, data, work / f"run_{k}", logs[k], args) for k, t in trees.items()}
    results: dict = {}
    try:
        for k in procs:
            _until_gate(procs[k], k, logs[k])
        while len(results) < len(procs):
            for k, proc in procs.items():
                if k in results:
                    continue
                proc.stdin.write("go\n")
                proc.stdin.flush()
                got = _until_gate(proc, k, logs[k])
                if got is not None:
                    results[k] = json.loads(got)
                    proc.wait()
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
    return results


def piece_ratios(a: dict, b: dict) -> dict:
    """B/A of the pieces, matched one by one: the set-ups and the median of the steps'."""
    if [k for k, _ in a["pieces"]] != [k for k, _ in b["pieces"]]:
        raise SystemExit("the two runs gated different pieces: not the same training")
    steps = [tb / ta for (k, ta), (_, tb) in zip(a["pieces"], b["pieces"]) if k == "step"]
    own = [tb / ta for ta, tb in zip(a["step_s"], b["step_s"])]
    cpu = [tb / ta for ta, tb in zip(a["step_cpu_s"], b["step_cpu_s"])]
    out = {"step_piece": statistics.median(steps), "run_step": statistics.median(own),
           "run_step_cpu": statistics.median(cpu)}
    for kind in dict.fromkeys(k for k, _ in a["pieces"] if k != "step"):
        ta = sum(t for k, t in a["pieces"] if k == kind)
        tb = sum(t for k, t in b["pieces"] if k == kind)
        out[kind] = tb / ta if ta else float("nan")
    out["all"] = sum(t for _, t in b["pieces"]) / sum(t for _, t in a["pieces"])
    out["cpu_self"], out["cpu_loader"] = b["cpu_self_s"] / a["cpu_self_s"], b["cpu_loader_s"] / a["cpu_loader_s"]
    return out


def _row(r: dict) -> str:
    by = {}
    for k, t in r["pieces"]:
        by[k] = by.get(k, 0.0) + t
    steps = sum(r["step_s"])
    return (f"{len(r['step_s']) * r['batch_size'] / steps:5.2f} img/s in run_step (median "
            f"{1000 * statistics.median(r['step_s']):.0f} ms); import {r['import_s']:.1f} s, "
            + ", ".join(f"{k} {v:.1f} s" for k, v in by.items())
            + f" (of it run_step {steps:.1f} s, waits {sum(r['wait_s']):.1f} s); CPU: {r['cpu_self_s']:.1f} s "
            f"this process, {r['cpu_loader_s']:.1f} s its loader workers")


def compare(args) -> dict:
    """``args.reps`` lock-step runs of the two trees; prints each and the ratios."""
    trees = {"A": Path(args.against).resolve(), "B": HERE.parents[1]}
    work = Path(args.work)
    data = make_learns_data(work / "data", tuple(int(v) for v in args.size.split("x")))
    print(f"A = {trees['A']}, B = {trees['B']}; data {data}; load average {os.getloadavg()}", flush=True)
    reps = []
    for rep in range(args.reps):
        order = trees if rep % 2 == 0 else dict(reversed(list(trees.items())))
        res = lock_step(order, data, work, args)
        for k in ("A", "B"):
            res[k]["batch_size"] = args.batch_size
            print(f"rep {rep + 1} {k}: {_row(res[k])}", flush=True)
        ratios = piece_ratios(res["A"], res["B"])
        equal = res["A"]["losses"] == res["B"]["losses"]
        reps.append({"runs": res, "ratios": ratios, "losses_equal": equal, "load": os.getloadavg()})
        print(f"rep {rep + 1} B/A: " + ", ".join(f"{k} {v:.3f}" for k, v in ratios.items())
              + f"; losses equal: {equal}; load average {os.getloadavg()[0]:.2f}", flush=True)
    summary = {k: statistics.median(r["ratios"][k] for r in reps) for k in reps[0]["ratios"]}
    print(f"median over {args.reps} reps, B/A: " + ", ".join(f"{k} {v:.3f}" for k, v in summary.items())
          + f"; every step's loss equal in every rep: {all(r['losses_equal'] for r in reps)}; "
          f"load average {os.getloadavg()}")
    return {"trees": {k: str(v) for k, v in trees.items()}, "reps": reps, "median_ratios": summary}


def _worker_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--size", default="64x80")
    ap.add_argument("--epochs", type=int, default=1, help="epochs per chunk (learns.py: 10)")
    ap.add_argument("--chunks", type=int, default=2, help="train() then resume() for each further chunk")
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--steps-per-epoch", type=int)
    ap.add_argument("--learns", help="run benchmarks/learns.py with these arguments instead (its phases gated)")


if __name__ == "__main__" and sys.argv[1:2] == ["worker"]:
    p = argparse.ArgumentParser()
    p.add_argument("worker")
    p.add_argument("--data", required=True)
    p.add_argument("--out", required=True)
    _worker_arguments(p)
    worker(p.parse_args())
