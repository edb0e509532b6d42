"""``pvnet-data inspect``: a text summary of a data set on disk."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pvnet_data.errors import DatasetError
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.files import file_sha256

__all__ = ["inspect_dataset"]


def _size(nbytes: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if nbytes < 1024 or unit == "TiB":
            return f"{nbytes:.1f} {unit}" if unit != "B" else f"{int(nbytes)} B"
        nbytes /= 1024.0
    return f"{nbytes:.1f} TiB"


def _provenance(m) -> str:
    p, src = m.provenance, m.source
    if "truncation" in p:
        return (f"source     {src['path']} ({src['name']}, spec hash {src['spec_hash']}), "
                f"truncation {p['truncation']['visible']} in {p['truncation']['size']} windows, "
                f"seed {p['truncation']['seed']}")
    if "import" in p:
        return f"imported   {src['path']} ({src['layout']} layout, split {src['split']})"
    return f"spec file  {p.get('spec_file')}  seed {m.spec['seed']}"


def inspect_dataset(path: str | Path, verify: bool = False) -> str:
    """Counts, objects, shards, sizes and the spec hash; with ``verify``, every
    shard's checksum is recomputed against the manifest."""
    ds = open_dataset(path, allow_incomplete=True)
    m = ds.manifest
    lines = [f"data set   {ds.root}  ({m.name}, spec hash {m.spec_hash}, pvnet-data {m.pvnet_data_version})",
             _provenance(m),
             f"samples    {len(ds)} in parts {', '.join(ds.parts)}", "objects"]
    for obj_id, o in sorted(ds.objects.items()):
        sym = ", symmetric" if o.get("symmetric") else ""
        lines.append(f"  {obj_id:>4}  {o['name']:<20} diameter {o['diameter'] * 1000:8.2f} mm, "
                     f"{len(o['keypoints_3d']) - 1} keypoints + centre{sym}")
    bad, unreadable = [], []
    readers = {}
    for part, _, reader in ds.shards():
        readers.setdefault(part, []).append(reader)
    for part in ds.parts:
        entry = m.parts[part]
        files = [ds.root / s.file for s in entry.shards]
        made = entry.count
        nbytes = sum(f.stat().st_size for f in files if f.exists())
        state = "complete" if entry.complete else f"INCOMPLETE ({len(files)} of {entry.num_shards} shards made)"
        if entry.skipped:
            state += f", {entry.skipped} of {entry.planned} planned samples skipped"
        per_obj: dict[int, int] = {}
        sizes = set()
        visib = []
        for reader in readers.get(part, []):
            try:
                table = reader.instance_table()
                sizes.update(tuple(int(v) for v in s) for s in reader.sizes())
            except DatasetError:  # damaged or truncated: counted below, and named by --verify
                unreadable.append(str(reader.path))
                continue
            for oid in table["obj_id"]:
                per_obj[int(oid)] = per_obj.get(int(oid), 0) + 1
            visib.extend(table["visib_fract"].tolist())
        size_txt = ", ".join(f"{w}x{h}" for h, w in sorted(sizes))
        lines.append(f"part {part}: kind {entry.kind}, {made} samples in {len(files)} shards "
                     f"of {entry.shard_size}, {_size(nbytes)} ({_size(nbytes / max(made, 1))} a sample), {state}")
        made_with = {k: v for k, v in entry.meta.items() if k != "per_object"}
        if made_with:  # how the part was made: a composite's source, occlusion and pool, a truncation's range...
            lines.append("  made with " + ", ".join(
                f"{k} " + (" ".join(f"{a}={b}" for a, b in v.items()) if isinstance(v, dict) else str(v))
                for k, v in made_with.items()))
        lines.append(f"  image size {size_txt}; instances per object "
                     + ", ".join(f"{k}: {v}" for k, v in sorted(per_obj.items())))
        if visib:
            v = np.asarray(visib)
            lines.append(f"  visib_fract min {v.min():.3f} median {np.median(v):.3f} max {v.max():.3f}")
        if verify:
            for s, f in zip(entry.shards, files):
                if not f.exists() or file_sha256(f) != s.sha256:
                    bad.append(str(f))
    if unreadable and not verify:
        lines.append(f"UNREADABLE {len(unreadable)} shard(s): {', '.join(unreadable)}; run with --verify, and rerun "
                     "the command that made the data set to make them again")
    if verify:
        if bad:
            raise DatasetError(ds.root, f"{len(bad)} shard(s) fail their checksum: {', '.join(bad)}; rerun the command "
                                        "that made the data set: it makes them again")
        lines.append("verify     every shard matches its checksum")
    return "\n".join(lines)
