"""Does the trainer learn? A CPU-sized learning benchmark (about 10 minutes on 2 cores).

Renders a small data set of the demo object (small images, a narrow range of
views), trains the bundled PVNet on it from scratch, and after every chunk of
epochs measures, on training renders and on held-out renders of the same object
(another seed, never trained on): the vote loss, the mean angle between the
predicted and the true vectors (degrees, over object pixels), the keypoint error
(pixels, RANSAC voting over the predicted mask) and the ADD accuracy at 10 % of
the diameter (whole images through voting and uncertainty-driven PnP). Writes
RUN/learns.json and RUN/learns.png (the curves).

    .venv/bin/python benchmarks/learns.py [--out /tmp/learns] [--epochs 12] [--chunks 3] [--quick]

learns.json also has each phase's seconds (render, each chunk's training and
measurement) and the load average at its end, and at the start: a run on a
machine shared with other work says so.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

__all__ = ["make_spec", "vector_errors", "measure", "plot", "main"]

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def make_spec(out: Path, count: int, seed: int, hw):
    """A spec like recipes/demo.yaml: small images, a narrow view range, renders only."""
    from pvnet_data.spec import DatasetSpec

    H, W = hw
    f = 572.4114 * W / 640
    return DatasetSpec.model_validate({
        "schema": 1, "name": f"learns_{seed}", "seed": seed,
        "objects": [{"id": 1, "name": "demo_duck", "mesh": str(REPO / "recipes/assets/demo_object.obj"),
                     "units": "m", "symmetric": False}],
        "keypoints": {"count": 8},
        "camera": {"width": W, "height": H, "K": [[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]]},
        "backgrounds": {"dir": None},
        "renders": {"count": count,
                    "viewpoints": {"elevation_deg": [20, 50], "azimuth_deg": [0, 90], "inplane_deg": [-15, 15],
                                   "distance_m": [0.3, 0.4], "center_jitter_px": 6},
                    "lighting": {"count": [1, 2], "intensity": [2.0, 6.0], "angle_from_camera_deg": [0, 70],
                                 "distance_m": [1.0, 2.0], "ambient": [0.15, 0.45], "color_jitter": 0.1}},
        "output": {"dir": str(out), "shard_size": 128, "image_format": "jpg"},
    })


def vector_errors(model, data, device, n: int, batch_size: int = 8) -> dict:
    """Vote loss and mean vector angle error (degrees) over the object pixels of the first ``n`` crops."""
    import torch

    from pvnet_data.pvnet.loader import make_loader
    from pvnet_data.pvnet.model import normalize
    from pvnet_data.pvnet.targets import batch_targets
    from pvnet_data.pvnet.train import pvnet_loss

    n = min(n, len(data))
    loader = make_loader(data, batch_size, 0, batches=[list(range(k, min(k + batch_size, n)))
                                                       for k in range(0, n, batch_size)])
    model.eval()
    votes, angles = [], []
    with torch.no_grad():
        for b in loader:
            b = {**b, **batch_targets(b, device)}
            seg, vertex = model(normalize(b["image"].to(device)))
            _, loss_vote, _ = pvnet_loss(seg, vertex, b["label"], b["vertex"])
            votes.append(float(loss_vote) * len(b["image"]))
            for k in range(len(b["image"])):
                c = int(b["class"][k])
                obj = b["label"][k] == c + 1
                if c < 0 or not obj.any():
                    continue
                pred, gt = vertex[k, c][..., obj], b["vertex"][k][..., obj]  # (K+1, 2, P)
                cos = (pred * gt).sum(1) / pred.norm(dim=1).clamp_min(1e-9)
                angles.append(float(torch.rad2deg(torch.arccos(cos.clamp(-1, 1))).mean()))
    model.train()
    return {"vote_loss": sum(votes) / max(n, 1), "angle_deg": sum(angles) / max(len(angles), 1)}


def measure(run: Path, sets: dict, device: str, n: int, pose_n: int) -> dict:
    import torch

    from pvnet_data.pvnet.checkpoint import load_model
    from pvnet_data.pvnet.hooks import pose_validation, validate
    from pvnet_data.pvnet.loader import make_loader

    model, classes = load_model(run, device)
    dev = torch.device(device)
    row = {}
    for name, data in sets.items():
        r = vector_errors(model, data, dev, n)
        m = min(n, len(data))
        v = validate(model, make_loader(data, 8, 0, batches=[list(range(k, min(k + 8, m))) for k in range(0, m, 8)]),
                     classes, dev, n)
        p = pose_validation(model, classes, data, dev, pose_n)
        row[name] = {**r, "kp_err_px": v["val_kp_err_px"], "iou": v["val_iou"], "found": v["val_found"],
                     "add_10": p["val_add_s_10"], "proj_5px": p["val_proj_5px"]}
    return row


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [("vote_loss", "vote loss", True), ("angle_deg", "vector angle error (deg)", False),
            ("kp_err_px", "keypoint error (px)", True), ("add_10", "ADD accuracy at 10% diameter", False)]
    fig, axes = plt.subplots(1, 4, figsize=(17, 3.8))
    for ax, (key, title, log) in zip(axes, keys):
        for name, style in (("train", "o-"), ("held_out", "s--")):
            ax.plot([r["epoch"] for r in rows], [r[name][key] for r in rows], style, label=name)
        ax.set(title=title, xlabel="epoch")
        if log:
            ax.set_yscale("log")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _render_sets(args, hw) -> dict:
    """The training and held-out renders (seeds 0 and 1); their part folders."""
    from renderers import RendererFactory

    from pvnet_data import render_dataset

    sets = {}
    for name, count, seed in (("train", args.train_renders, 0), ("held_out", args.held_renders, 1)):
        spec = make_spec(args.out / "data" / name, count, seed, hw)
        render_dataset(spec, RendererFactory("osmesa", 1), workers=1, progress=False, overwrite=True)
        sets[name] = args.out / "data" / name / "renders"
    return sets


def _train_and_measure(args, hw, sets: dict, eval_sets: dict, phases: list) -> list:
    """Train in ``args.chunks`` chunks (train(), then resume()), measuring after
    each; the rows, and each phase's seconds and load average in ``phases``."""
    from pvnet_data.pvnet.train import resume, train
    from pvnet_data.spec import AugmentSpec, TrainSpec

    run = args.out / "run"
    if run.exists():
        import shutil

        shutil.rmtree(run)
    spec = TrainSpec(epochs=max(1, args.epochs // args.chunks), batch_size=args.batch_size, lr=1e-3,
                     lr_step_epochs=max(1, int(args.epochs * 0.75)), input_size=hw, val_every=10 ** 6,
                     val_samples=args.measure, val_pose_samples=0, log_every=10, workers=args.workers,
                     augment=AugmentSpec(crop_scale=(0.9, 1.1), rotate_p=0.5, rotate_deg=(-15, 15)))
    rows = []
    for c in range(args.chunks):
        epochs = args.epochs * (c + 1) // args.chunks
        t0 = time.perf_counter()
        if c == 0:
            train(spec.model_copy(update={"epochs": epochs}), [sets["train"]], [], run, device=args.device,
                  progress=False)
        else:
            resume(run, {"epochs": epochs}, device=args.device, progress=False)
        phases.append(_phase(f"train to epoch {epochs}", t0))
        t0 = time.perf_counter()
        row = {"epoch": epochs, **measure(run, eval_sets, args.device, args.measure, args.pose)}
        phases.append(_phase(f"measure at epoch {epochs}", t0))
        rows.append(row)
        print(f"epoch {epochs}: " + "; ".join(
            f"{k}: vote {v['vote_loss']:.4f}, angle {v['angle_deg']:.1f} deg, kp {v['kp_err_px']:.2f} px, "
            f"ADD {100 * v['add_10']:.0f} %" for k, v in row.items() if k != "epoch"), flush=True)
    return rows


def _phase(name: str, t0: float) -> dict:
    """A phase's seconds since ``t0`` and the load average at its end (is the machine idle?)."""
    return {"phase": name, "s": time.perf_counter() - t0, "load_1min": os.getloadavg()[0]}


QUICK = {"train_renders": 48, "held_renders": 16, "epochs": 4, "chunks": 2, "measure": 8, "pose": 4}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("/tmp/learns"))
    ap.add_argument("--train-renders", type=int, default=200)
    ap.add_argument("--held-renders", type=int, default=48)
    ap.add_argument("--size", default="64x80", help="image and crop HxW (multiples of 8)")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--chunks", type=int, default=4, help="measure after each of this many chunks of epochs")
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--measure", type=int, default=24, help="crops per set for loss, angle and keypoint error")
    ap.add_argument("--pose", type=int, default=16, help="whole images per set for ADD")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--quick", action="store_true", help="a smoke run of every phase (a few minutes): "
                    + ", ".join(f"--{k.replace('_', '-')} {v}" for k, v in QUICK.items()))
    args = ap.parse_args()
    if args.quick:
        vars(args).update(QUICK)

    from pvnet_data import open_dataset
    from pvnet_data.pvnet.data import PVNetData, class_table

    hw = tuple(int(v) for v in args.size.split("x"))
    load_start = os.getloadavg()
    t_start = time.perf_counter()
    sets = _render_sets(args, hw)
    phases = [_phase("render", t_start)]
    ds = {k: open_dataset(p) for k, p in sets.items()}
    classes = class_table(list(ds.values()))
    eval_sets = {k: PVNetData([d], [(0, j) for j in range(len(d))], classes, hw, None) for k, d in ds.items()}
    rows = _train_and_measure(args, hw, sets, eval_sets, phases)
    t_train = sum(p["s"] for p in phases if p["phase"].startswith("train"))
    result = {"rows": rows, "settings": {**vars(args), "out": str(args.out)}, "render_s": phases[0]["s"],
              "train_s": t_train, "measure_s": sum(p["s"] for p in phases if p["phase"].startswith("measure")),
              "total_s": time.perf_counter() - t_start, "phases": phases, "load_average_start": load_start,
              "load_average_end": os.getloadavg(), "cpus": os.cpu_count()}
    (args.out / "learns.json").write_text(json.dumps(result, indent=1))
    plot(rows, args.out / "learns.png")
    print(f"wrote {args.out}/learns.json and learns.png in {result['total_s']:.0f} s (render "
          f"{result['render_s']:.0f} s, train {t_train:.0f} s, measure {result['measure_s']:.0f} s; load average "
          f"{load_start[0]:.2f} at the start, {result['load_average_end'][0]:.2f} at the end)")


if __name__ == "__main__":
    main()
