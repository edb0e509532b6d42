"""From PVNet's outputs to poses and the paper's metrics (``pvnet-data evaluate``
and ``pvnet-data predict``)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import torch

from pvnet_data import metrics
from pvnet_data.store.dataset import open_dataset
from pvnet_data.errors import PvnetDataError
from pvnet_data.geometry import project_points
from pvnet_data.pvnet.model import normalize
from pvnet_data.pvnet.pnp import epnp, uncertainty_pnp
from pvnet_data.pvnet.voting import instance_masks, ransac_vote


@torch.no_grad()
def predict_poses(model, classes, rgb: np.ndarray, K: np.ndarray, device="cpu", pnp: str = "uncertainty",
                  seed: int = 0, min_pixels: int = 50) -> list[dict]:
    """Poses of every instance PVNet finds in ``rgb`` (H, W, 3) uint8 under K: per
    class, the predicted pixels split into instances by centre voting, then
    keypoint voting per instance and PnP."""
    seg, vertex = model(normalize(torch.from_numpy(np.ascontiguousarray(rgb))[None].to(device)))
    labels = seg.argmax(1)[0]
    found = []
    for c, obj_id in enumerate(classes.obj_ids):
        mask = labels == c + 1
        if int(mask.sum()) < min_pixels:
            continue
        field = vertex[0, c].float()
        field = field / field.norm(dim=1, keepdim=True).clamp_min(1e-9)
        for k, inst in enumerate(instance_masks(mask, field[-1], min_pixels=min_pixels, seed=seed)):
            r = ransac_vote(inst, field, seed=seed + 7919 * k)
            mean, cov = r.mean.cpu().numpy().astype(np.float64), r.cov.cpu().numpy().astype(np.float64)
            kp3 = np.asarray(classes.keypoints_3d[c])
            try:
                R, t = uncertainty_pnp(kp3, mean, cov, K) if pnp == "uncertainty" else epnp(kp3, mean, K)
            except ValueError:
                continue
            found.append({"obj_id": obj_id, "name": classes.names[c], "R": R, "t": t, "keypoints_2d": mean,
                          "cov": cov, "pixels": int(inst.sum()), "center_2d": mean[-1]})
    return found


def _match(gt_instances, predictions):
    """Pairs (gt index, prediction or None): each prediction of the same object
    used once, nearest projected centre first."""
    used, pairs = set(), []
    for g, inst in enumerate(gt_instances):
        cands = [(np.linalg.norm(p["center_2d"] - inst["keypoints_2d"][-1]), i) for i, p in enumerate(predictions)
                 if p["obj_id"] == inst["obj_id"] and i not in used]
        if cands:
            _, i = min(cands)
            used.add(i)
            pairs.append((g, predictions[i]))
        else:
            pairs.append((g, None))
    return pairs


def draw_poses(rgb, K, poses, corners_by_obj, color) -> np.ndarray:
    """3D boxes of ``poses`` ((obj_id, R, t) tuples) drawn on ``rgb`` in ``color`` (RGB)."""
    import cv2

    from pvnet_data.geometry import BBOX_EDGES

    img = rgb.copy()
    for obj_id, R, t in poses:
        c = project_points(corners_by_obj[obj_id], K, R, t)
        for a, b in BBOX_EDGES:
            if np.all(np.isfinite(c[[a, b]])) and np.abs(c[[a, b]]).max() < 1e5:
                cv2.line(img, tuple(int(round(v * 16)) for v in c[a]), tuple(int(round(v * 16)) for v in c[b]),
                         color, 2, cv2.LINE_AA, shift=4)
    return img


def evaluate(run, data_paths, out, pnp: str = "uncertainty", device: str = "cpu", limit: int | None = None,
             pictures: int = 12, progress: bool = True) -> dict:
    """Evaluate a trained run on data sets: a per-object table (ADD(-S) at 10 % of
    the diameter, 2D projection at 5 px, 5 cm 5 degrees, ADD(-S) AUC up to 10 cm,
    mask IoU), accuracy-threshold curves and pictures (ground truth green,
    prediction blue), written to ``out``."""
    import cv2
    from tqdm import tqdm

    from pvnet_data.assets.models import load_mesh
    from pvnet_data.pvnet.train import load_model

    model, classes = load_model(run, device)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[int, dict] = {}
    pics = 0
    for path in data_paths:
        ds = open_dataset(path)
        points = {oid: np.asarray(load_mesh(info["model_path"], "m").vertices) for oid, info in ds.objects.items()}
        corners = {oid: info["corners_3d"] for oid, info in ds.objects.items()}
        n = len(ds) if limit is None else min(limit, len(ds))
        for i in tqdm(range(n), desc=f"evaluate {Path(path).name}", disable=not progress, unit="img"):
            s = ds[i]
            preds = predict_poses(model, classes, s["rgb"], s["K"], device, pnp, seed=i)
            shown = []
            for g, p in _match([x for x in s["instances"] if x["obj_id"] in classes.obj_ids], preds):
                inst = [x for x in s["instances"] if x["obj_id"] in classes.obj_ids][g]
                oid = inst["obj_id"]
                info = ds.objects[oid]
                r = rows.setdefault(oid, {"name": info["name"], "diameter": info["diameter"],
                                          "symmetric": bool(info.get("symmetric")), "add": [], "proj": [],
                                          "te": [], "re": [], "iou": []})
                if p is None:
                    for k in ("add", "proj", "te", "re"):
                        r[k].append(np.nan)
                    continue
                pts = points[oid]
                r["add"].append(metrics.add_or_adds(p["R"], p["t"], inst["R"], inst["t"], pts, r["symmetric"]))
                r["proj"].append(metrics.proj2d(p["R"], p["t"], inst["R"], inst["t"], inst["K"], pts))
                r["te"].append(metrics.translation_error(p["t"], inst["t"]))
                r["re"].append(metrics.rotation_error_deg(p["R"], inst["R"]))
                shown.append((oid, p["R"], p["t"]))
            if pics < pictures:
                gt = [(x["obj_id"], x["R"], x["t"]) for x in s["instances"] if x["obj_id"] in corners]
                img = draw_poses(draw_poses(s["rgb"], s["K"], gt, corners, (0, 255, 0)), s["K"], shown, corners,
                                 (40, 90, 255))
                cv2.imwrite(str(out / f"result_{pics:03d}.png"), img[..., ::-1])
                pics += 1
    if not rows:
        raise PvnetDataError(f"{data_paths[0]}: no instance of the model's objects {list(classes.obj_ids)} to evaluate")
    table = []
    for oid, r in sorted(rows.items()):
        table.append({"obj_id": oid, "name": r["name"], "instances": len(r["add"]),
                      "add_s_10": metrics.add_accuracy(r["add"], r["diameter"]),
                      "proj_5px": metrics.accuracy(r["proj"], 5.0),
                      "cm5_deg5": metrics.cm_degree_accuracy(r["te"], r["re"]),
                      "add_s_auc": metrics.auc(r["add"], 0.1),
                      "metric": "ADD-S" if r["symmetric"] else "ADD",
                      "mean_add_mm": float(np.nanmean(r["add"]) * 1000) if np.isfinite(r["add"]).any() else None})
    mean = {"obj_id": "mean", "name": "", "instances": sum(t["instances"] for t in table),
            **{k: float(np.mean([t[k] for t in table])) for k in ("add_s_10", "proj_5px", "cm5_deg5", "add_s_auc")},
            "metric": "", "mean_add_mm": None}
    result = {"run": str(run), "data": [str(p) for p in data_paths], "pnp": pnp, "objects": table, "mean": mean}
    (out / "results.json").write_text(json.dumps(result, indent=1) + "\n")
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table + [mean])
    _plot_curves(rows, out / "curves.png")
    return result


def _plot_curves(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for oid, r in sorted(rows.items()):
        th, acc = metrics.accuracy_curve(np.asarray(r["add"]) / r["diameter"], 0.3, 300)
        a.plot(th, acc, label=f"{r['name']} ({'ADD-S' if r['symmetric'] else 'ADD'})")
        th, acc = metrics.accuracy_curve(r["proj"], 20.0, 200)
        b.plot(th, acc, label=r["name"])
    a.axvline(0.1, color="gray", ls=":")
    b.axvline(5.0, color="gray", ls=":")
    a.set(xlabel="threshold (fraction of the diameter)", ylabel="accuracy", title="ADD(-S)", ylim=(0, 1))
    b.set(xlabel="threshold (pixels)", ylabel="accuracy", title="2D projection", ylim=(0, 1))
    a.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def format_table(result: dict) -> str:
    lines = [f"{'object':<16} {'n':>5} {'ADD(-S) 10%':>12} {'2D proj 5px':>12} {'5cm 5deg':>9} {'AUC 10cm':>9}"]
    for t in result["objects"] + [result["mean"]]:
        name = t["name"] or "mean"
        lines.append(f"{name:<16} {t['instances']:>5} {100 * t['add_s_10']:>11.1f}% {100 * t['proj_5px']:>11.1f}% "
                     f"{100 * t['cm5_deg5']:>8.1f}% {100 * t['add_s_auc']:>8.1f}%")
    return "\n".join(lines) + f"\n(PnP: {result['pnp']})"
