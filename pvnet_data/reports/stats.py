"""``pvnet-data stats``: an HTML report of a data set, with plots (matplotlib
PNGs) and a JSON of the same numbers: view directions over the sphere per
object, distance and in-plane histograms, visible fractions, instances per
image, object counts, keypoints in the image and visible, and, for truncated
sets, the share of each object inside its window. Read from the shards'
annotation tables; no image is decoded."""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from pvnet_data.geometry import look_at_R_cam_from_obj
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.outputs import staged_output

__all__ = ["instance_table", "view_angles", "compute_stats", "write_report"]


def instance_table(ds) -> dict:
    """Every instance's annotations, as arrays (:meth:`Dataset.instance_table`),
    and per-sample counts, kinds and (truncated sets) in-window fractions."""
    table = ds.instance_table()
    out = {k: table.get(k, np.zeros((0,))) for k in ("obj_id", "R", "t", "visib_fract", "keypoints_in_image",
                                                     "keypoints_visible")}
    out["per_image"] = np.bincount(table["sample"], minlength=len(ds)) if table else np.zeros(len(ds), np.int64)
    kinds, in_window = [], []
    for part, _, reader in ds.shards():
        kinds.extend(reader.kinds())
        if part == "truncated":
            in_window.extend(p["in_window_fract"] for p in reader.params())
    out["in_window_fract"] = np.asarray(in_window)
    out["kinds"] = kinds
    return out


def view_angles(R: np.ndarray, t: np.ndarray, centres: np.ndarray):
    """Elevation and azimuth (degrees) of the camera seen from each object's centre
    (``centres`` (N, 3), object frame), the distance to it, and the camera's roll
    about its optical axis."""
    centre_obj = -np.einsum("nji,nj->ni", R, t) - centres  # camera centre, from the object's centre
    dist = np.linalg.norm(centre_obj, axis=1)
    d = centre_obj / np.maximum(dist[:, None], 1e-12)
    el = np.degrees(np.arcsin(np.clip(d[:, 2], -1, 1)))
    az = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 360.0
    roll = np.empty(len(R))
    for i in range(len(R)):
        Rr = R[i] @ look_at_R_cam_from_obj(d[i]).T
        roll[i] = np.degrees(np.arctan2(Rr[1, 0], Rr[0, 0]))
    return el, az, dist, roll


def compute_stats(path) -> dict:
    ds = open_dataset(path)
    tab = instance_table(ds)
    centres = np.array([ds.objects[int(o)]["center_3d"] for o in tab["obj_id"]]).reshape(-1, 3)
    el, az, dist, roll = view_angles(tab["R"].reshape(-1, 3, 3), tab["t"].reshape(-1, 3), centres) \
        if len(tab["R"]) else (np.zeros(0),) * 4
    stats = {"data_set": str(ds.root), "parts": ds.parts, "samples": len(ds), "instances": int(len(tab["obj_id"])),
             "kinds": {k: tab["kinds"].count(k) for k in sorted(set(tab["kinds"]))}, "objects": {}}
    for oid in sorted(ds.objects):
        sel = tab["obj_id"] == oid
        entry = {"name": ds.objects[oid]["name"], "instances": int(sel.sum())}
        if sel.any():
            entry.update(elevation_deg=_summary(el[sel]), azimuth_deg=_summary(az[sel]), distance_m=_summary(dist[sel]),
                         inplane_deg=_summary(roll[sel]), visib_fract=_summary(tab["visib_fract"][sel]))
            if len(tab["keypoints_in_image"]):
                entry["keypoints_in_image_fract"] = float(tab["keypoints_in_image"][sel].mean())
                entry["keypoints_visible_fract"] = float(tab["keypoints_visible"][sel].mean())
        stats["objects"][str(oid)] = entry
    stats["instances_per_image"] = {str(k): int(v) for k, v in enumerate(np.bincount(tab["per_image"]))} \
        if len(tab["per_image"]) else {}
    if len(tab["in_window_fract"]):
        stats["in_window_fract"] = _summary(tab["in_window_fract"])
    return stats, tab, (el, az, dist, roll), ds


def _summary(x) -> dict:
    x = np.asarray(x, np.float64)
    return {"min": float(x.min()), "p05": float(np.percentile(x, 5)), "median": float(np.median(x)),
            "p95": float(np.percentile(x, 95)), "max": float(x.max()), "mean": float(x.mean())}


class _Figures:
    """Saves matplotlib figures beside the page and remembers their captions."""

    def __init__(self, out: Path, plt):
        self.out, self.plt, self.saved = out, plt, []

    def save(self, fig, name: str, caption: str) -> None:
        fig.tight_layout()
        fig.savefig(self.out / name, dpi=90)
        self.plt.close(fig)
        self.saved.append((name, caption))


def _plot_views(figs: _Figures, ds, tab, el, az) -> None:
    for oid in sorted(ds.objects):
        sel = tab["obj_id"] == oid
        if not sel.any():
            continue
        name = ds.objects[oid]["name"]
        fig, ax = figs.plt.subplots(1, 2, figsize=(11, 3.8))
        # Equal-area bins: uniform in azimuth and in sin(elevation).
        h = ax[0].hist2d(az[sel], np.sin(np.radians(el[sel])), bins=[36, 18], range=[[0, 360], [-1, 1]], cmap="viridis")
        fig.colorbar(h[3], ax=ax[0], label="views")
        ax[0].set(xlabel="azimuth (deg)", ylabel="sin(elevation)", title=f"{name}: view directions (equal-area bins)")
        ax[1].scatter(az[sel], el[sel], s=2, alpha=0.4)
        ax[1].set(xlabel="azimuth (deg)", ylabel="elevation (deg)", xlim=(0, 360), ylim=(-90, 90),
                  title=f"{name}: every view")
        figs.save(fig, f"views_{oid}.png", f"{html.escape(name)}: camera directions seen from the object")


def _plot_poses(figs: _Figures, tab, dist, roll) -> None:
    fig, ax = figs.plt.subplots(1, 3, figsize=(14, 3.6))
    ax[0].hist(dist, bins=40)
    ax[0].set(xlabel="distance (m)", ylabel="instances", title="distance to the camera")
    ax[1].hist(roll, bins=36, range=(-180, 180))
    ax[1].set(xlabel="in-plane angle (deg)", title="roll about the optical axis")
    ax[2].hist(tab["visib_fract"], bins=40, range=(0, 1))
    ax[2].set(xlabel="visib_fract", title="visible fraction")
    figs.save(fig, "poses.png", "distances, in-plane angles and visible fractions of all instances")


def _plot_counts(figs: _Figures, ds, tab) -> None:
    has_flags = len(tab["keypoints_in_image"]) > 0
    fig, ax = figs.plt.subplots(1, 3 if has_flags else 2, figsize=(14 if has_flags else 9.5, 3.6))
    counts = np.bincount(tab["per_image"]) if len(tab["per_image"]) else np.zeros(1)
    ax[0].bar(np.arange(len(counts)), counts)
    ax[0].set(xlabel="annotated instances", ylabel="images", title="instances per image")
    names = [ds.objects[o]["name"] for o in sorted(ds.objects)]
    ax[1].bar(names, [int((tab["obj_id"] == o).sum()) for o in sorted(ds.objects)])
    ax[1].set(title="instances per object")
    ax[1].tick_params(axis="x", rotation=45)
    if has_flags:
        kin = tab["keypoints_in_image"].mean(0)
        kvis = tab["keypoints_visible"].mean(0)
        k = np.arange(len(kin))
        ax[2].bar(k - 0.2, kin, 0.4, label="in image")
        ax[2].bar(k + 0.2, kvis, 0.4, label="visible")
        ax[2].set(xlabel="keypoint (last: centre)", ylabel="fraction of instances", ylim=(0, 1.05),
                  title="keypoints in the image / visible")
        ax[2].legend()
    figs.save(fig, "counts.png", "instances per image and per object; keypoints in the image and visible")
    if len(tab["in_window_fract"]):
        fig, ax = figs.plt.subplots(figsize=(6, 3.6))
        ax.hist(tab["in_window_fract"], bins=40, range=(0, 1))
        ax.set(xlabel="share of the whole silhouette inside the window", ylabel="samples",
               title="truncation: in-window fraction")
        figs.save(fig, "truncation.png", "truncated samples: the share of each target object kept in its crop")


def _page(ds, stats: dict, figures: list) -> str:
    def cell(o, key, sub=None):
        v = o.get(key)
        v = v.get(sub) if isinstance(v, dict) and sub else v
        return f"{v:.3f}" if isinstance(v, float) else "not stored"

    rows = "".join(f"<tr><td>{html.escape(o['name'])}</td><td>{o['instances']}</td>"
                   f"<td>{cell(o, 'visib_fract', 'median')}</td><td>{cell(o, 'keypoints_in_image_fract')}</td>"
                   f"<td>{cell(o, 'keypoints_visible_fract')}</td></tr>" for o in stats["objects"].values())
    imgs = "".join(f'<figure><img src="{n}" alt="{c}"><figcaption>{c}</figcaption></figure>' for n, c in figures)
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>pvnet-data: {html.escape(str(ds.root))}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1400px}} table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 10px;text-align:right}} img{{max-width:100%}} figure{{margin:1em 0}}</style>
</head><body><h1>{html.escape(ds.manifest.name)}</h1>
<p>{html.escape(str(ds.root))}: {stats['samples']} samples, {stats['instances']} instances in parts
{html.escape(', '.join(ds.parts))}; kinds {html.escape(json.dumps(stats['kinds']))}; spec hash {ds.manifest.spec_hash}.
The numbers are in <a href="stats.json">stats.json</a>.</p>
<table><tr><th>object</th><th>instances</th><th>median visib_fract</th><th>keypoints in image</th>
<th>keypoints visible</th></tr>{rows}</table>{imgs}</body></html>"""


def write_report(path, out, overwrite: bool = False) -> Path:
    """Write ``out/index.html``, its PNG plots and ``out/stats.json``; an earlier
    report in ``out`` is replaced only with ``overwrite``, and a folder that is
    not a report of ours never (:func:`pvnet_data.store.outputs.claim_output`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with staged_output(out, overwrite, (open_dataset(path).root,), kind="report") as tmp:  # refused before reading
        stats, tab, (el, az, dist, roll), ds = compute_stats(path)
        figs = _Figures(tmp, plt)
        _plot_views(figs, ds, tab, el, az)
        _plot_poses(figs, tab, dist, roll)
        _plot_counts(figs, ds, tab)
        (tmp / "stats.json").write_text(json.dumps(stats, indent=1) + "\n")
        (tmp / "index.html").write_text(_page(ds, stats, figs.saved))
    return Path(out) / "index.html"
