"""``pvnet-data inspect``: a text summary of a data set on disk."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pvnet_data.store.dataset import open_dataset
from pvnet_data.errors import DatasetError
from pvnet_data.store.shards import file_sha256


def _size(nbytes: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if nbytes < 1024 or unit == "TiB":
            return f"{nbytes:.1f} {unit}" if unit != "B" else f"{int(nbytes)} B"
        nbytes /= 1024.0
    return f"{nbytes:.1f} TiB"


def _provenance(m: dict) -> str:
    if "truncation" in m:
        return (f"source     {m['source']['path']} ({m['source']['name']}, spec hash {m['source']['spec_hash']}), "
                f"truncation {m['truncation']['visible']} in {m['truncation']['size']} windows, "
                f"seed {m['truncation']['seed']}")
    if "import" in m:
        return f"imported   {m['source']['path']} ({m['source']['layout']} layout, split {m['source']['split']})"
    return f"spec file  {m.get('spec_file')}  seed {m['spec']['seed']}"


def inspect_dataset(path: str | Path, verify: bool = False) -> str:
    """Counts, objects, shards, sizes and the spec hash; with ``verify``, every
    shard's checksum is recomputed against the manifest."""
    import h5py

    ds = open_dataset(path, allow_incomplete=True)
    m = ds.manifest
    lines = [f"data set   {ds.root}  ({m['name']}, spec hash {m['spec_hash']}, pvnet-data {m['pvnet_data_version']})",
             _provenance(m),
             f"samples    {len(ds)} in parts {', '.join(ds.parts)}", "objects"]
    for obj_id, o in sorted(ds.objects.items()):
        sym = ", symmetric" if o.get("symmetric") else ""
        lines.append(f"  {obj_id:>4}  {o['name']:<20} diameter {o['diameter'] * 1000:8.2f} mm, "
                     f"{len(o['keypoints_3d']) - 1} keypoints + centre{sym}")
    bad = []
    for part in ds.parts:
        entry = m["parts"][part]
        files = [ds.root / s["file"] for s in entry["shards"]]
        made = sum(s["count"] for s in entry["shards"])
        nbytes = sum(f.stat().st_size for f in files if f.exists())
        planned = entry.get("planned", entry["count"])
        state = "complete" if entry.get("complete") else f"INCOMPLETE ({len(files)} of {-(-planned // entry['shard_size'])} shards made)"
        if entry.get("skipped"):
            state += f", {entry['skipped']} of {planned} planned samples skipped"
        per_obj: dict[int, int] = {}
        sizes = set()
        visib = []
        for f in files:
            with h5py.File(f, "r") as h:
                for oid in h["instances/obj_id"][()]:
                    per_obj[int(oid)] = per_obj.get(int(oid), 0) + 1
                sizes.update(tuple(int(v) for v in s) for s in h["size"][()])
                visib.extend(h["instances/visib_fract"][()].tolist())
        size_txt = ", ".join(f"{w}x{h}" for h, w in sorted(sizes))
        lines.append(f"part {part}: kind {entry['kind']}, {made} samples in {len(files)} shards "
                     f"of {entry['shard_size']}, {_size(nbytes)} ({_size(nbytes / max(made, 1))} a sample), {state}")
        lines.append(f"  image size {size_txt}; instances per object "
                     + ", ".join(f"{k}: {v}" for k, v in sorted(per_obj.items())))
        if visib:
            v = np.asarray(visib)
            lines.append(f"  visib_fract min {v.min():.3f} median {np.median(v):.3f} max {v.max():.3f}")
        if verify:
            for s, f in zip(entry["shards"], files):
                if not f.exists() or file_sha256(f) != s["sha256"]:
                    bad.append(str(f))
    if verify:
        if bad:
            raise DatasetError(ds.root, f"{len(bad)} shard(s) fail their checksum: {', '.join(bad)}")
        lines.append("verify     every shard matches its checksum")
    return "\n".join(lines)
