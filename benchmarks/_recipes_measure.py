"""The recipe benchmark's measurements (benchmarks/recipes.py): a trained run
on a test subset, through the code of ``pvnet-data evaluate``; the table and
the plot of every recipe, seed and subset.

Per test subset, one pass over its whole images: the network's forward pass,
then per image what ``pvnet-data evaluate`` does (``poses_from_outputs``:
instances by centre voting, RANSAC keypoint voting, uncertainty-driven PnP;
``instance_errors``: ground truth matched to predictions by the nearest centre,
ADD(-S) and 2D projection errors; ``object_table``: the accuracies, a missed
instance counting as wrong), and from the same outputs the keypoint error of
each matched instance (the mean distance of its voted keypoints to the true
ones, as the trainer's validation measures it) and the mask IoU of each image
(the predicted object pixels against the annotated ones,
``pvnet_data.metrics.mask_iou``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["METRICS", "measure_run", "table_rows", "markdown_table", "plot"]

#: (key, column title, scale for the table, is a fraction)
METRICS = (("add_s_10", "ADD(-S) 10 %", 100, True), ("proj_5px", "2D proj. 5 px", 100, True),
           ("kp_err_px", "keypoint error (px)", 1, False), ("mask_iou", "mask IoU", 1, True))


def _batches(ds, n: int, size: int):
    """Lists of ``(index, sample)`` of at most ``size`` images of one shape."""
    batch = []
    for i in range(n):
        s = ds[i]
        if batch and (len(batch) == size or batch[0][1]["rgb"].shape != s["rgb"].shape):
            yield batch
            batch = []
        batch.append((i, s))
    if batch:
        yield batch


def _image_figures(sample, classes, labels, found, objects, points, rows, kp_errors) -> float:
    """One image's pose errors into ``rows`` (evaluate's way), its matched
    instances' keypoint errors into ``kp_errors``; returns its mask IoU."""
    from pvnet_data import metrics
    from pvnet_data.pvnet.evaluate import _add_to_rows
    from pvnet_data.pvnet.predict import instance_errors

    known = [x for x in sample["instances"] if x["obj_id"] in classes.obj_ids]
    for e in instance_errors(known, found, objects, points):
        _add_to_rows(rows, e, objects[e.obj_id])
        if e.found:
            diff = np.asarray(e.prediction["keypoints_2d"]) - np.asarray(e.instance["keypoints_2d"])
            kp_errors.append(float(np.linalg.norm(diff, axis=-1).mean()))
    ids = [k + 1 for k, x in enumerate(sample["instances"]) if x["obj_id"] in classes.obj_ids]
    return metrics.mask_iou(labels > 0, np.isin(sample["mask"], ids))


def measure_run(run, data_path, device: str = "cpu", limit: int | None = None, batch_size: int = 8) -> dict:
    """ADD(-S) at 10 % of the diameter, 2D projection at 5 px, keypoint error
    and mask IoU of the model in ``run`` on the data set (part) ``data_path``."""
    import torch

    from pvnet_data import open_dataset
    from pvnet_data.pvnet.checkpoint import load_model
    from pvnet_data.pvnet.evaluate import object_table
    from pvnet_data.pvnet.model import normalize
    from pvnet_data.pvnet.predict import poses_from_outputs

    model, classes = load_model(run, device)
    model.eval()
    ds = open_dataset(data_path)
    n = len(ds) if limit is None else min(limit, len(ds))
    rows, kp_errors, ious, points = {}, [], [], {}
    with torch.no_grad():
        for batch in _batches(ds, n, batch_size):
            images = torch.from_numpy(np.stack([s["rgb"] for _, s in batch])).to(device)
            seg, vertex = model(normalize(images))
            for b, (i, s) in enumerate(batch):
                found = poses_from_outputs(seg[b], vertex[b], classes, s["K"], "uncertainty", i)
                labels = seg[b].argmax(0).cpu().numpy()
                ious.append(_image_figures(s, classes, labels, found, ds.objects, points, rows, kp_errors))
    if not rows:
        raise ValueError(f"{data_path}: no instance of the model's objects to measure")
    _, mean = object_table(rows)
    return {"images": n, "instances": mean["instances"], "no_pose": mean["no_pose"],
            "add_s_10": mean["add_s_10"], "proj_5px": mean["proj_5px"],
            "kp_err_px": float(np.mean(kp_errors)) if kp_errors else None, "kp_instances": len(kp_errors),
            "mask_iou": float(np.mean(ious))}


def table_rows(results: dict, recipes, subsets, seeds) -> list[dict]:
    """One row per recipe and subset: each metric per seed and their mean.

    ``results[recipe][seed][subset]`` is :func:`measure_run`'s dict."""
    rows = []
    for recipe in recipes:
        for subset in subsets:
            row = {"recipe": recipe, "subset": subset}
            for key, *_ in METRICS:
                values = [results[recipe][str(seed)][subset][key] for seed in seeds]
                finite = [v for v in values if v is not None and math.isfinite(v)]
                row[key] = values
                row[f"{key}_mean"] = float(np.mean(finite)) if finite else None
            row["instances"] = results[recipe][str(seeds[0])][subset]["instances"]
            rows.append(row)
    return rows


def _cell(values, scale: int, fraction: bool) -> str:
    def one(v):
        if v is None or not math.isfinite(v):
            return "-"
        return f"{scale * v:.0f}" if fraction and scale == 100 else f"{v:.2f}"
    return " / ".join(one(v) for v in values)


def markdown_table(rows: list[dict], seeds) -> str:
    """The rows as a markdown table, each cell the seeds' figures (``seed 0 / seed 1``)."""
    head = "| recipe | test subset | instances | " + " | ".join(
        f"{title}{' (%)' if scale == 100 else ''}" for _, title, scale, _ in METRICS) + " |"
    lines = [head, "|---|---|---:|" + "---:|" * len(METRICS)]
    for r in rows:
        cells = [_cell(r[key], scale, frac) for key, _, scale, frac in METRICS]
        lines.append(f"| {r['recipe']} | {r['subset']} | {r['instances']} | " + " | ".join(cells) + " |")
    lines.append(f"\nEach cell: training seed {' / '.join(str(s) for s in seeds)}.")
    return "\n".join(lines)


def plot(rows: list[dict], recipes, subsets, path) -> None:
    """One panel per metric: a bar per recipe and subset at the seeds' mean,
    each seed's figure a dot on it (the spread between seeds)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(16, 4.2))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(METRICS))
    width = 0.8 / len(recipes)
    by = {(r["recipe"], r["subset"]): r for r in rows}
    for ax, (key, title, _, fraction) in zip(axes, METRICS):
        for k, recipe in enumerate(recipes):
            x = np.arange(len(subsets)) + (k - (len(recipes) - 1) / 2) * width
            means = [by[recipe, s][f"{key}_mean"] for s in subsets]
            ax.bar(x, [np.nan if m is None else m for m in means], width, label=recipe, color=f"C{k}", alpha=0.7)
            for xi, s in zip(x, subsets):
                vals = [v for v in by[recipe, s][key] if v is not None and math.isfinite(v)]
                ax.plot([xi] * len(vals), vals, "k.", ms=5)
        ax.set_xticks(np.arange(len(subsets)), subsets)
        ax.set_title(title)
        if fraction:
            ax.set_ylim(0, 1)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
