"""Training images per second (forward, backward, Adam step) and data-loading
images per second (decode, augment, targets, collate, with the DataLoader's
workers), at 480x640 and at 256x256, on the demo data set. Says whether loading
keeps up with the model.

Loading is measured twice in the same run, so that a machine loaded by others
slows both alike: ``reference`` (each sample made by ``PVNetData[i]`` and
batched by the default collate, as before) and ``trainer`` (the trainer's
loader, ``pvnet.loader.make_loader``: whole compact batches filled in the
workers), and their ratio is printed. The trainer's batches carry no vector
targets (the trainer makes them on its device, ``pvnet.targets.batch_targets``):
the rate is also printed with that work done here on ``--device`` after loading
(on a CPU it competes with the workers for the same cores). A training step also makes
its targets on the device first, as ``Trainer.run_step`` does.

    .venv/bin/python benchmarks/train_throughput.py [--data out/demo] [--batch-size 4] [--device cpu]

Make the data first: `pvnet-data render recipes/demo.yaml`.

``--against TREE`` times training instead, as ``benchmarks/learns.py`` trains
(its data, settings, ``train()`` then ``resume()``), with TREE's code (a git
worktree of another commit) against this tree's, each run in its own process,
alternating A B A B (``benchmarks/_train_ab.py``)::

    git worktree add /tmp/train_old 94a943b
    .venv/bin/python benchmarks/train_throughput.py --against /tmp/train_old --reps 4 [--epochs 1] [--chunks 2]
    .venv/bin/python benchmarks/train_throughput.py --against /tmp/train_old --reps 2 \
        --learns "--epochs 2 --chunks 2 --train-renders 48 --held-renders 16"   # learns.py's phases, small
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

__all__ = ["main", "throughput"]

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(REPO / "out" / "demo"))
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--batches", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--sizes", default="480x640,256x256", help="HxW,... to measure")
    ap.add_argument("--no-train", action="store_true", help="measure loading only")
    ab = ap.add_argument_group("--against: training time of two trees, alternating")
    ab.add_argument("--against", type=Path, help="the other tree (A; this one is B)")
    ab.add_argument("--reps", type=int, default=4)
    ab.add_argument("--work", type=Path, default=Path("/tmp/train_ab"), help="data and run folders")
    ab.add_argument("--size", default="64x80")
    ab.add_argument("--epochs", type=int, default=1, help="epochs per chunk (learns.py: 10)")
    ab.add_argument("--chunks", type=int, default=2, help="train(), then resume() for each further chunk")
    ab.add_argument("--steps-per-epoch", type=int)
    ab.add_argument("--learns", help="run each tree's benchmarks/learns.py whole with these arguments (quoted), "
                                     "its phases in turns, instead of the training alone")
    args = ap.parse_args()
    if args.against is not None:
        sys.path.insert(0, str(REPO / "benchmarks"))
        from _train_ab import compare

        if "--batch-size" not in sys.argv:
            args.batch_size = 8  # learns.py's
        if "--workers" not in sys.argv:
            args.workers = 1
        result = compare(args)
        if args.json:
            args.json.write_text(json.dumps(result, indent=1))
        return
    rows = throughput(args)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


def throughput(args) -> list:
    """Loading (and, without ``--no-train``, training) images per second at each size."""
    import torch

    from pvnet_data import open_dataset
    from pvnet_data.pvnet.data import PVNetData, class_table
    from pvnet_data.pvnet.loader import make_loader
    from pvnet_data.pvnet.model import PVNet
    from pvnet_data.pvnet.targets import batch_targets
    from pvnet_data.spec import AugmentSpec

    dev = torch.device(args.device)
    ds = open_dataset(args.data)
    classes = class_table([ds])
    rows = []
    for hw in [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]:
        data = PVNetData([ds], [(0, j) for j in range(len(ds))], classes, hw, AugmentSpec())
        picks = list(range(0, len(ds), 7))
        need = (args.batches + 1) * args.batch_size
        picks = (picks * (need // max(len(picks), 1) + 1))[:need]

        def with_targets(b):  # what a training step starts with: the vector targets made on the device
            batch_targets(b, dev)
            if dev.type == "cuda":
                torch.cuda.synchronize()

        def rate(loader, finish=None):
            """Loading rate, and with ``finish`` run on each batch; returns the
            batches as loaded (their targets are made again by each step, as
            in training, not kept: at 640x480 they are ~0.9 GB a batch)."""
            it = iter(loader)
            next(it)  # workers started
            t0 = time.perf_counter()
            got = [next(it) for _ in range(args.batches)]
            t_load = time.perf_counter() - t0
            if finish is not None:
                for b in got:
                    finish(b)
            t_all = time.perf_counter() - t0
            n = args.batches * args.batch_size
            return n / t_load, n / t_all, got

        ref, _, _ = rate(torch.utils.data.DataLoader(data, batch_size=args.batch_size, num_workers=args.workers,
                                                     sampler=picks))
        batches = [picks[k:k + args.batch_size] for k in range(0, len(picks), args.batch_size)]
        load, load_targets, batches = rate(make_loader(data, args.batch_size, args.workers, batches=batches),
                                           with_targets)
        print(f"{hw[0]}x{hw[1]}: loading {load:.1f} img/s (trainer's loader) vs {ref:.1f} img/s (reference), "
              f"x{load / ref:.2f}, {args.workers} workers, batch {args.batch_size}; {load_targets:.1f} img/s "
              f"(x{load_targets / ref:.2f}) with the vector targets then made on {dev} in this process")
        if args.no_train:
            rows.append({"size": f"{hw[0]}x{hw[1]}", "load_img_per_s": load, "reference_load_img_per_s": ref,
                         "load_and_targets_img_per_s": load_targets, "targets_device": str(dev),
                         "workers": args.workers, "batch_size": args.batch_size})
            continue
        train = _train_rate(PVNet(classes.num_classes, classes.num_keypoints).to(dev), batches, dev, args)
        rows.append({"size": f"{hw[0]}x{hw[1]}", "train_img_per_s": train, "load_img_per_s": load,
                     "reference_load_img_per_s": ref, "loading_keeps_up": load >= train, "workers": args.workers,
                     "device": str(dev), "threads": torch.get_num_threads(), "batch_size": args.batch_size})
        print(f"{hw[0]}x{hw[1]}: training {train:.2f} img/s, loading {load:.2f} img/s with {args.workers} workers "
              f"({'keeps up' if load >= train else 'does NOT keep up'})")
    return rows


def _train_rate(model, batches, dev, args) -> float:
    """Training images per second over ``batches`` (after one warm-up step), as
    ``Trainer.run_step`` trains: the targets made on the device, then forward,
    backward and Adam's step."""
    import torch

    from pvnet_data.pvnet.model import normalize
    from pvnet_data.pvnet.targets import batch_targets
    from pvnet_data.pvnet.train import pvnet_loss

    opt = torch.optim.Adam(model.parameters(), 1e-3)

    def step(b):
        t = batch_targets(b, dev)
        seg, vertex = model(normalize(b["image"].to(dev)))
        loss, _, _ = pvnet_loss(seg, vertex, t["label"], t["vertex"])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if dev.type == "cuda":
            torch.cuda.synchronize()

    step(batches[0])
    t0 = time.perf_counter()
    for b in batches:
        step(b)
    return args.batches * args.batch_size / (time.perf_counter() - t0)


if __name__ == "__main__":
    main()
