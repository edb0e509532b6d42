"""PVNet's poses against the ground truth: the paper's metrics per object, curves
and pictures (``pvnet-data evaluate``)."""

from __future__ import annotations

import csv
import json
import logging
import sys
from pathlib import Path

import cv2
import numpy as np

from pvnet_data import metrics
from pvnet_data.errors import PvnetDataError
from pvnet_data.geometry import BBOX_EDGES, project_points
from pvnet_data.progress import progress_bar
from pvnet_data.pvnet.checkpoint import load_model
from pvnet_data.pvnet.device import resolve_device
from pvnet_data.pvnet.objects import object_mesh, other_objects
from pvnet_data.pvnet.predict import instance_errors, predict_in_batches
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.outputs import staged_output

log = logging.getLogger(__name__)

__all__ = ["draw_poses", "evaluate", "object_table", "format_table"]


def draw_poses(rgb, K, poses, corners_by_obj, color) -> np.ndarray:
    """3D boxes of ``poses`` drawn on a copy of ``rgb``.

    Args:
        rgb: the image, (H, W, 3) uint8 RGB.
        K: the (3, 3) intrinsics.
        poses: ``(obj_id, R, t)`` tuples.
        corners_by_obj: obj_id -> the (8, 3) corners of its 3D bounding box.
        color: the lines' RGB colour.

    Returns:
        The drawn image.
    """
    img = rgb.copy()
    for obj_id, R, t in poses:
        c = project_points(corners_by_obj[obj_id], K, R, t)
        for a, b in BBOX_EDGES:
            if np.all(np.isfinite(c[[a, b]])) and np.abs(c[[a, b]]).max() < 1e5:
                cv2.line(img, tuple(int(round(v * 16)) for v in c[a]), tuple(int(round(v * 16)) for v in c[b]),
                         color, 2, cv2.LINE_AA, shift=4)
    return img


def evaluate(run, data_paths, out, pnp: str = "uncertainty", device: str = "cpu", limit: int | None = None,
             pictures: int = 12, progress: bool = True, batch_size: int = 8, overwrite: bool = False,
             allow_other_objects: bool = False) -> dict:
    """Evaluate a trained run on data sets: a per-object table (ADD(-S) at 10 % of
    the diameter, 2D projection at 5 px, 5 cm 5 degrees, ADD(-S) AUC up to 10 cm),
    accuracy-threshold curves and pictures (ground truth green, prediction blue),
    written to ``out`` (results.json, results.csv, curves.png, result_NNN.png).

    Args:
        run: the run folder (or its model.pt).
        data_paths: data sets (or parts) to evaluate on.
        out: the results folder, written whole at the end (staged beside it);
            an earlier evaluation there is replaced only with ``overwrite``,
            any other folder never (:func:`pvnet_data.store.outputs.claim_output`).
        pnp: ``"uncertainty"`` or ``"epnp"``.
        device: where to run the model (``cpu``, ``cuda``, ``cuda:1``), checked
            to exist before anything is read.
        limit: evaluate on the first ``limit`` samples of each data set.
        pictures: how many result pictures to draw.
        progress: show a progress bar.
        batch_size: images of one size put through the network at once
            (then voting and PnP per image, on the device): the same steps
            as one image at a time, but the network's outputs can differ
            between batch sizes in float rounding.
        allow_other_objects: evaluate, with a warning, where an id of the
            model's names another object in a data set
            (:mod:`pvnet_data.pvnet.objects`); without it that is refused
            before anything is written.

    Returns:
        The results: ``run``, ``data``, ``pnp``, ``objects`` (one row per object)
        and ``mean``.
    """
    device = resolve_device(device)
    model, classes = load_model(run, device)
    datasets = [open_dataset(p) for p in data_paths]  # all of them checked before anything is written
    if not any(set(ds.objects) & set(classes.obj_ids) for ds in datasets):
        found = sorted({oid for ds in datasets for oid in ds.objects})
        raise PvnetDataError(f"{data_paths[0]}: none of the model's objects {list(classes.obj_ids)} is in "
                             f"{'this data set' if len(datasets) == 1 else 'these data sets'} (objects {found})")
    model_file = Path(run) if Path(run).is_file() else Path(run) / "model.pt"
    points = [_check_objects(run, path, ds, classes, allow_other_objects) for path, ds in zip(data_paths, datasets)]
    for line in trained_on_warnings(model_file.parent / "settings.json", data_paths, datasets):
        log.warning(line)
    inputs = [model_file, *(ds.root for ds in datasets)]
    try:
        with staged_output(out, overwrite, inputs, kind="evaluation") as tmp:
            result = _evaluate_into(tmp, run, data_paths, datasets, points, model, classes, pnp, device, limit,
                                    pictures, progress, batch_size)
    except OSError as exc:
        raise PvnetDataError(f"--out {out}: cannot write the results ({exc.strerror or exc})") from None
    return result


def _check_objects(run, path, ds, classes, allow: bool) -> dict:
    """Refuse (or with ``allow`` warn) when an id of the model's names another
    object in the data set ``ds`` at ``path`` (:func:`pvnet_data.pvnet.objects.other_objects`).

    Returns:
        obj_id -> the vertices (metres) of each of the model's objects in the
        data set, for ADD (read once here).
    """
    meshes = {oid: object_mesh(info) for oid, info in ds.objects.items() if oid in classes.obj_ids}
    others = other_objects(classes, ds.objects, meshes)
    if others:
        what = "; ".join(
            f"obj {oid} is {ds.objects[oid]['name']!r} here (diameter {1000 * ds.objects[oid]['diameter']:.1f} mm), "
            f"{classes.names[classes.index(oid)]!r} in the model (diameter "
            f"{1000 * classes.diameters[classes.index(oid)]:.1f} mm): {why}" for oid, why in others)
        head = f"{path}: the model {run} was trained on other objects: {what}"
        if not allow:
            raise PvnetDataError(f"{head}; its poses would be measured against meshes it never learnt. Evaluate on "
                                 "data sets of the model's objects, or pass --allow-other-objects to evaluate anyway")
        log.warning(f"{head}; evaluating anyway (--allow-other-objects): its figures are of poses of other objects")
    return {oid: m.vertices for oid, m in meshes.items() if m is not None}


def trained_on_warnings(settings_file: Path, data_paths, datasets) -> list[str]:
    """A warning for each data set the run in ``settings_file`` was trained on
    (the same samples: its spec hash is among the run's training data's): its
    figures would say how well the model fits what it saw, not how well it
    generalizes."""
    try:
        trained = set(json.loads(Path(settings_file).read_text()).get("data_hashes", []))
    except (OSError, ValueError, AttributeError):
        return []
    return [f"{path}: the model was trained on this data set (spec hash {ds.manifest.spec_hash}, in "
            f"{settings_file}); its figures say how well the model fits what it saw, not how well it does on new "
            "images: evaluate on held-out data (a data set made with another seed, or real images)"
            for path, ds in zip(data_paths, datasets) if ds.manifest.spec_hash in trained]


def _evaluate_into(out: Path, run, data_paths, datasets, model_points, model, classes, pnp, device, limit, pictures,
                   progress, batch_size) -> dict:
    """The body of :func:`evaluate`, writing into the staged folder ``out``;
    ``model_points``: per data set, obj_id -> its model's vertices."""
    rows: dict[int, dict] = {}
    pics = 0
    for path, ds, points in zip(data_paths, datasets, model_points):
        corners = {oid: info["corners_3d"] for oid, info in ds.objects.items()}
        n = len(ds) if limit is None else min(limit, len(ds))
        samples = ((i, ds[i]) for i in range(n))
        # The bar counts images evaluated (forward pass, voting, PnP), not images read.
        results = progress_bar(predict_in_batches(model, classes, samples, device, pnp, batch_size), total=n,
                               desc=f"evaluate {Path(path).name}", disable=not progress, unit="img")
        for _, s, found in results:
            known = [x for x in s["instances"] if x["obj_id"] in classes.obj_ids]
            shown = []
            for e in instance_errors(known, found, ds.objects, points):
                _add_to_rows(rows, e, ds.objects[e.obj_id])
                if e.found:
                    shown.append((e.obj_id, e.prediction["R"], e.prediction["t"]))
            if pics < pictures:
                gt = [(x["obj_id"], x["R"], x["t"]) for x in s["instances"] if x["obj_id"] in corners]
                img = draw_poses(draw_poses(s["rgb"], s["K"], gt, corners, (0, 255, 0)), s["K"], shown, corners,
                                 (40, 90, 255))
                cv2.imwrite(str(out / f"result_{pics:03d}.png"), img[..., ::-1])
                pics += 1
    if not rows:
        raise PvnetDataError(f"{data_paths[0]}: no instance of the model's objects {list(classes.obj_ids)} to evaluate")
    if progress:
        print(f"evaluate: {sum(len(r['add']) for r in rows.values())} instances; writing results.json, results.csv "
              "and curves.png", file=sys.stderr, flush=True)
    table, mean = object_table(rows)
    result = {"run": str(run), "data": [str(p) for p in data_paths], "pnp": pnp, "objects": table, "mean": mean}
    _write_results(result, out)
    _plot_curves(rows, out / "curves.png")
    return result


def _add_to_rows(rows: dict, e, info: dict) -> None:
    """Append one instance's errors to its object's row (made on first sight);
    an instance without a pose, or with errors that are not finite, has NaN
    errors: a failure."""
    r = rows.setdefault(e.obj_id, {"name": info["name"], "diameter": info["diameter"],
                                   "symmetric": bool(info.get("symmetric")), "add": [], "proj": [], "te": [],
                                   "re": []})
    errors = [float(getattr(e, key)) for key in ("add", "proj", "te", "re")]
    if not (e.found and np.all(np.isfinite(errors))):
        errors = [float("nan")] * 4
    for key, value in zip(("add", "proj", "te", "re"), errors):
        r[key].append(value)


def object_table(rows: dict) -> tuple[list[dict], dict]:
    """The per-object results and their mean from the collected errors.

    Args:
        rows: obj_id -> ``name``, ``diameter``, ``symmetric`` and lists of errors
            ``add``, ``proj``, ``te``, ``re`` (NaN for a missed instance).

    Returns:
        ``(table, mean)``: one dict per object (sorted by obj_id) and the row of
        their means. A missed instance (no pose) counts as wrong in every
        accuracy and in ``no_pose``; ``mean_add_mm`` and ``median_add_mm`` are
        over the instances with a pose (None when none has one).
    """
    table = []
    for oid, r in sorted(rows.items()):
        add = np.asarray(r["add"], np.float64)
        posed = add[np.isfinite(add)]
        table.append({"obj_id": oid, "name": r["name"], "instances": len(r["add"]),
                      "no_pose": int(len(add) - len(posed)),
                      "add_s_10": metrics.add_accuracy(r["add"], r["diameter"]),
                      "proj_5px": metrics.accuracy(r["proj"], 5.0),
                      "cm5_deg5": metrics.cm_degree_accuracy(r["te"], r["re"]),
                      "add_s_auc": metrics.auc(r["add"], 0.1),
                      "metric": "ADD-S" if r["symmetric"] else "ADD",
                      "mean_add_mm": float(posed.mean() * 1000) if len(posed) else None,
                      "median_add_mm": float(np.median(posed) * 1000) if len(posed) else None})
    mean = {"obj_id": "mean", "name": "", "instances": sum(t["instances"] for t in table),
            "no_pose": sum(t["no_pose"] for t in table),
            **{k: float(np.mean([t[k] for t in table])) for k in ("add_s_10", "proj_5px", "cm5_deg5", "add_s_auc")},
            "metric": "", "mean_add_mm": None, "median_add_mm": None}
    return table, mean


def _write_results(result: dict, out: Path) -> None:
    (out / "results.json").write_text(json.dumps(result, indent=1) + "\n")
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(result["objects"][0]))
        w.writeheader()
        w.writerows(result["objects"] + [result["mean"]])


def _plot_curves(rows, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4))  # no pyplot: nothing to import but the figure and its canvas
    FigureCanvasAgg(fig)
    a, b = fig.subplots(1, 2)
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


def format_table(result: dict) -> str:
    """The results of :func:`evaluate` as a text table, one line per object and the mean."""
    lines = [f"{'object':<16} {'n':>5} {'ADD(-S) 10%':>12} {'2D proj 5px':>12} {'5cm 5deg':>9} {'AUC 10cm':>9} "
             f"{'no pose':>8}"]
    for t in result["objects"] + [result["mean"]]:
        name = t["name"] or "mean"
        lines.append(f"{name:<16} {t['instances']:>5} {100 * t['add_s_10']:>11.1f}% {100 * t['proj_5px']:>11.1f}% "
                     f"{100 * t['cm5_deg5']:>8.1f}% {100 * t['add_s_auc']:>8.1f}% {t.get('no_pose', 0):>8}")
    return "\n".join(lines) + f"\n(PnP: {result['pnp']})"
