"""``pvnet-data inspect``: a text summary of a data set on disk."""

from __future__ import annotations

from collections import Counter

from pathlib import Path

import numpy as np

from pvnet_data.errors import DatasetError
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.sample import SceneCamera

__all__ = ["inspect_dataset", "summarize"]


def _n(count: int, noun: str) -> str:
    """``1 shard``, ``3 shards``."""
    return f"{count} {noun}{'' if count == 1 else 's'}"


def _size(nbytes: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if nbytes < 1024 or unit == "TiB":
            return f"{nbytes:.1f} {unit}" if unit != "B" else f"{int(nbytes)} B"
        nbytes /= 1024.0
    return f"{nbytes:.1f} TiB"


def _window(size) -> str:
    """A truncation's window size as ``WxH``, or the source's own size (``None``)."""
    return "source-sized" if size is None else "x".join(str(v) for v in size)


def _made_with(key: str, value) -> str:
    if isinstance(value, dict):
        return f"{key} " + " ".join(f"{a}={b}" for a, b in value.items())
    if key == "size":
        return f"windows {_window(value)}"
    return f"{key} {value}"


def _provenance(m) -> str:
    p, src = m.provenance, m.source
    if "truncation" in p:
        return (f"source     {src['path']} ({src['name']}, spec hash {src['spec_hash']}), "
                f"truncation {p['truncation']['visible']} in {_window(p['truncation']['size'])} windows, "
                f"seed {p['truncation']['seed']}")
    if "import" in p:
        return f"imported   {src['path']} ({src['layout']} layout, split {src['split']})"
    return f"spec file  {p.get('spec_file')}  seed {(m.spec or {}).get('seed')}"


def _v(values, fmt: str = ".2f") -> str:
    """A vector as ``(a, b, c)``."""
    return "(" + ", ".join(format(float(v), fmt) for v in values) + ")"


def _room_texture(p: dict) -> str:
    """A scene's room texture as drawn (its params' ``room_texture``; ``texture`` alone before it was recorded)."""
    room = p.get("room_texture") or {"name": p.get("texture"), "kind": "?"}
    if room.get("kind") == "pbr":
        normal = f" ({room['normal_convention']})" if "normal_convention" in room else ""
        maps = ", ".join(f"{kind} {name}{normal if kind == 'normal' else ''}" for kind, name in room["maps"].items())
        return f"room texture {room['name']}: PBR set, {maps}"
    if room.get("kind") == "image":
        crop = room.get("crop")
        how = (f", scaled x{crop['scale']:.3f} from {crop['of'][0]}x{crop['of'][1]}, crop at ({crop['x0']}, "
               f"{crop['y0']})" if crop else "")
        return f"room texture {room['name']}: image{how}"
    return f"room texture {room['name']}"


def _light(light: dict) -> str:
    colour = f"colour {_v(light['color'])}"
    if light["kind"] == "directional":
        return f"    light directional {light['intensity']:.2f} lx {colour}, towards {_v(light['direction'])}"
    drawn = (f" (drawn: {light['distance_m']:.2f} m from the targets' centre, elevation {light['elevation_deg']:.1f}, "
             f"azimuth {light['azimuth_deg']:.1f} deg, irradiance {light['irradiance']:.2f})"
             if "irradiance" in light else "")
    return (f"    light spot {light['intensity']:.2f} cd {colour} at {_v(light['position'])}, towards "
            f"{_v(light['direction'])}, cone {light['cone_deg']:.1f} deg{drawn}")


def _origin(d: dict | None) -> str:
    """A distractor's origin as its params record it: a BOP folder's object, or a primitive's draw."""
    if not d:
        return "distractor"
    if "bop_models" in d:
        return f"distractor: obj_id {d['obj_id']} of {d['bop_models']}"
    sizes = ", ".join(f"{k[:-2].replace('_', ' ')} {_v(v, '.3f') if isinstance(v, list) else format(v, '.3f')} m"
                      for k, v in d.items() if k.endswith("_m"))
    return f"distractor: {d.get('primitive', '?')}, {sizes}, colour {tuple(d.get('color', ()))}"


def _object(o: dict) -> str:
    what = f"{o['name']} (obj_id {o['obj_id']})" if o.get("obj_id") is not None else \
        f"{o['name']} ({_origin(o.get('distractor'))})"
    keep = "the mesh's own"
    return (f"    object {what}: colour x {_v(o['color_scale'], '.3f')}, roughness "
            f"{keep if o.get('roughness') is None else format(o['roughness'], '.3f')}, metallic "
            f"{keep if o.get('metallic') is None else format(o['metallic'], '.3f')}")


def _scene_draws(first: dict, textures: dict[int, str]) -> list[str]:
    """What the first stored view of a part of scenes was made of (its params:
    the scene's texture, lights, ambient and materials, the view's camera), and
    how often each room texture was drawn over the part's scenes."""
    lines = [f"  scene {first.get('scene')} as drawn (every view's params hold its scene's draws): "
             f"{_room_texture(first)}; ambient {first.get('ambient', 0.0):.3f}"]
    lines += [_light(light) for light in first.get("lights", [])]
    lines += [_object(o) for o in first.get("objects", [])]
    if "distance_m" in first:
        lines.append(f"  its view {first.get('view')}: camera {first['distance_m']:.3f} m from scene object "
                     f"{first.get('target')}'s centre, elevation {first['elevation_deg']:.1f}, azimuth "
                     f"{first['azimuth_deg']:.1f}, roll {first['inplane_deg']:.1f} deg")
    counts = Counter(textures.values())
    top = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
    more = f", and {len(top) - 5} more" if len(top) > 5 else ""
    lines.append(f"  room textures drawn ({_n(len(counts), 'texture')} over {_n(len(textures), 'scene')}): "
                 + ", ".join(f"{name} {_n(n, 'scene')}" for name, n in top[:5]) + more)
    return lines


def summarize(path: str | Path, verify: bool = True) -> tuple[str, list[str]]:
    """The summary of :func:`inspect_dataset` and the problems it found (each a
    line naming the shard): shards that cannot be read and, with ``verify``,
    shards whose bytes differ from their checksum in the manifest."""
    ds = open_dataset(path, allow_incomplete=True, verify=verify)
    m = ds.manifest
    lines = [f"data set   {ds.root}  ({m.name}, spec hash {m.spec_hash}, pvnet-data {m.pvnet_data_version})",
             _provenance(m),
             f"samples    {len(ds)} in parts {', '.join(ds.parts)}", "objects"]
    for obj_id, o in sorted(ds.objects.items()):
        sym = ", symmetric" if o.get("symmetric") else ""
        lines.append(f"  {obj_id:>4}  {o['name']:<20} diameter {o['diameter'] * 1000:8.2f} mm, "
                     f"{len(o['keypoints_3d']) - 1} keypoints + centre{sym}")
    problems: list[str] = []
    readers = {}
    for part, _, reader in ds.shards():
        readers.setdefault(part, []).append(reader)
    for part in ds.parts:
        entry = m.parts[part]
        files = [ds.root / s.file for s in entry.shards]
        made = entry.count
        nbytes = sum(f.stat().st_size for f in files if f.exists())
        damaged = []
        per_obj: dict[int, int] = {}
        sizes = set()
        visib, redraws = [], 0
        placements: dict[int, int] = {}  # scene: its placements drawn (every view of a scene has the same)
        textures: dict[int, str] = {}  # scene: its room texture
        first: dict | None = None  # the params of the part's first stored view
        for reader in readers.get(part, []):
            try:
                table = reader.instance_table()
                sizes.update(tuple(int(v) for v in s) for s in reader.sizes())
            except DatasetError as exc:  # damaged, truncated, missing: its samples are not counted
                damaged.append(reader.path.name)
                problems.append(str(exc))
                continue
            for oid in table["obj_id"]:
                per_obj[int(oid)] = per_obj.get(int(oid), 0) + 1
            visib.extend(table["visib_fract"].tolist())
            if entry.kind == "scene":  # views drawn again: out of the room, too near an object, no target seen
                for p in reader.params():
                    camera = SceneCamera.from_params(p)
                    redraws += (camera.view_redraws or 0) if camera is not None else 0
                    placements[int(p.get("scene", -1))] = int(p.get("placement_attempts", 1))
                    textures[int(p.get("scene", -1))] = str(p.get("texture"))
                    first = p if first is None else first
        state = "complete" if entry.complete else f"INCOMPLETE ({len(files)} of {_n(entry.num_shards, 'shard')} made)"
        if damaged:
            state = f"DAMAGED: {len(damaged)} of {_n(len(files), 'shard')} cannot be read ({', '.join(damaged)})"
        if entry.skipped:
            state += f", {entry.skipped} of {_n(entry.planned, 'planned sample')} skipped"
        if entry.kind == "scene":
            state += f", {_n(redraws, 'view')} drawn again (out of the room, too near an object or no target seen)"
            again = sum(n - 1 for n in placements.values())
            state += (f", {_n(again, 'placement')} drawn again in {sum(n > 1 for n in placements.values())} of "
                      f"{_n(len(placements), 'scene')} (still moving, or a pile through the ceiling)")
        size_txt = ", ".join(f"{w}x{h}" for h, w in sorted(sizes))
        lines.append(f"part {part}: kind {entry.kind}, {_n(made, 'sample')} in {_n(len(files), 'shard')} "
                     f"of {entry.shard_size}, {_size(nbytes)} ({_size(nbytes / max(made, 1))} a sample), {state}")
        made_with = {k: v for k, v in entry.meta.items() if k != "per_object"}
        if made_with:  # how the part was made: a composite's source, occlusion and pool, a truncation's range...
            lines.append("  made with " + ", ".join(_made_with(k, v) for k, v in made_with.items()))
        lines.append(f"  image size {size_txt}; annotated instances of each object (obj_id: count) "
                     + ", ".join(f"{k}: {v}" for k, v in sorted(per_obj.items())))
        if visib:
            v = np.asarray(visib)
            lines.append(f"  visib_fract min {v.min():.3f} median {np.median(v):.3f} max {v.max():.3f}")
        if first is not None:
            lines += _scene_draws(first, textures)
    if verify and not problems:
        lines.append("verify     every shard matches its checksum")
    elif not verify:
        lines.append("verify     skipped (--quick): shards opened, checksums not compared")
    return "\n".join(lines), problems


def inspect_dataset(path: str | Path, verify: bool = True) -> str:
    """Counts, objects, shards, sizes and the spec hash of a data set; with
    ``verify`` (the default) every shard is also compared with its checksum.
    Raises :class:`~pvnet_data.errors.DatasetError` naming every shard that is
    damaged or cannot be read (:func:`summarize` gives the summary as well)."""
    report, problems = summarize(path, verify)
    if problems:
        raise DatasetError(Path(path), f"{len(problems)} shard(s) damaged or unreadable: " + "; ".join(problems))
    return report
