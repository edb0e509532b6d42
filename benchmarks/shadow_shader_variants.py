"""Can a scene view's colour pass be made cheaper without changing a byte?

pyrender's PBR forward pass (``mesh.frag``) filters each of the scene's two
shadow maps with a 3x3 grid of bilinear compares, 36 fetches a light, 72 a
pixel, and that pass is most of a scene view on a CPU (``docs/benchmarks.md``,
``scenes_plain_pyrender.py --breakdown``). This script takes the installed
pyrender's own ``mesh.frag``, rewrites it in ways that give the same result
for every pixel, and measures each against the original in alternation, each
run a process of its own making the scenes recipe (``render_dataset``, 1
worker, the step timers of ``benchmarks/_scenes_breakdown.py``):

* ``original``: pyrender's shader, as the renderer uses it;
* ``guard``: each light's shadow computed only where that light adds
  anything (``if (any(notEqual(res, vec3(0.0))))``): where ``res`` is zero
  (the surface faces away, or lies outside the spot's cone) the original
  multiplies zero by ``1 - shadow``, which is zero whatever the shadow is;
* ``texel-fetch``: the 36 compares read their texel with ``texelFetch`` at the
  integer index the original's coordinate names (``floor(uv * size + 0.5)``
  plus 0 or 1, wrapped as the map's ``GL_REPEAT``), instead of a
  ``texture()`` lookup at the texel's corner under ``GL_NEAREST``, which with
  a power-of-two map (pyrender's 2048) names the same texel.

Each run's rgb, depth, mask and instance datasets are digested (sha256 over
the shards' datasets, the JPEG and PNG bytes as stored), so that the table
says whether the variant changed a byte, beside the colour pass's ms a view.

    .venv/bin/python benchmarks/shadow_shader_variants.py [--scenes 4] [--views 6] [--repeat 2]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCENES = REPO / "recipes" / "scenes.yaml"
VARIANTS = ("original", "guard", "texel-fetch")

__all__ = ["variant_source", "main"]

_SHADOW_BLOCK = re.compile(r"(#ifdef (?:DIRECTIONAL|SPOT)_LIGHT_SHADOWS\n)((?:        .*\n){6}"
                           r"        res = res \* \(1\.0 - shadow\);\n)(#endif)")
_CORNER_FETCHES = re.compile(r"    float (lb|lt|rb|rt) = texture2DCompare\(depths, centroidUV\+texelSize\*"
                             r"vec2\((\d)\.0, (\d)\.0\), compare\);\n")


def _guarded(source: str) -> str:
    def guard(m: re.Match) -> str:
        body = "".join("    " + line + "\n" for line in m.group(2).splitlines())
        return f"{m.group(1)}        if (any(notEqual(res, vec3(0.0)))) {{\n{body}        }}\n{m.group(3)}"

    out, n = _SHADOW_BLOCK.subn(guard, source)
    if n != 2:
        raise SystemExit(f"the installed pyrender's mesh.frag has {n} shadow blocks where 2 were expected")
    return out


def _texel_fetch(source: str) -> str:
    fetches = _CORNER_FETCHES.findall(source)
    if len(fetches) != 4:
        raise SystemExit(f"the installed pyrender's mesh.frag has {len(fetches)} corner fetches, 4 expected")
    first = _CORNER_FETCHES.search(source)
    lines = ["    ivec2 k = ivec2(floor(uv*size+0.5));\n", "    ivec2 m = ivec2(size) - 1;\n"]
    lines += [f"    float {name} = compare > texelFetch(depths, (k + ivec2({dx}, {dy})) & m, 0).r ? 1.0 : 0.0;\n"
              for name, dx, dy in fetches]
    rest = _CORNER_FETCHES.sub("", source[first.start():])
    return source[:first.start()] + "".join(lines) + rest


def variant_source(name: str) -> str:
    """The installed pyrender's ``mesh.frag`` as the variant ``name`` rewrites it."""
    import pyrender

    source = (Path(pyrender.__file__).parent / "shaders" / "mesh.frag").read_text()
    return {"original": lambda s: s, "guard": _guarded, "texel-fetch": _texel_fetch}[name](source)


def _digest(root: Path) -> str:
    import h5py
    import numpy as np

    h = hashlib.sha256()
    for path in sorted(root.rglob("*.h5")):
        with h5py.File(path, "r") as f:
            def visit(name, obj):
                if isinstance(obj, h5py.Dataset) and name.split("/")[0] in ("rgb", "depth", "mask", "instances"):
                    h.update(name.encode())
                    value = obj[()]
                    for item in (value if value.dtype == object else [np.ascontiguousarray(value)]):
                        h.update(bytes(item) if value.dtype == object else item.tobytes())
            f.visititems(visit)
    return h.hexdigest()


def _child(variant: str, shader: Path | None, scenes: int, views: int, out: Path) -> None:
    """One run, in this process: the scenes recipe with ``shader`` for pyrender's mesh.frag."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    import pvnet_data.renderers.pyrender_adapter as adapter
    from _scenes_breakdown import breakdown

    if shader is not None:
        get_program = adapter.ProgramCache.get_program

        def with_variant(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
            if fragment_shader == "mesh.frag" and self.shading == "pbr":
                fragment_shader = str(shader)
            return get_program(self, vertex_shader, fragment_shader, geometry_shader, defines)

        adapter.ProgramCache.get_program = with_variant
    r = breakdown(SCENES, [f"scenes.count={scenes}", f"scenes.views={views}"], "osmesa", out)
    print(json.dumps({"variant": variant, "views": r["views"], "total_s": r["total_s"],
                      "colour_ms": 1000 * r["seconds"]["colour"] / r["views"], "digest": _digest(out / "scenes")}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--views", type=int, default=6)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--child", nargs=3, metavar=("VARIANT", "SHADER", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        variant, shader, out = args.child
        _child(variant, None if shader == "-" else Path(shader), args.scenes, args.views, Path(out))
        return
    load = os.getloadavg()[0]
    rows: dict = {v: [] for v in VARIANTS}
    with tempfile.TemporaryDirectory(prefix="shadow-variants-") as tmp:
        shaders = {}
        for v in VARIANTS[1:]:
            shaders[v] = Path(tmp) / f"{v}.frag"
            shaders[v].write_text(variant_source(v))
        for rep in range(args.repeat):
            for v in (VARIANTS if rep % 2 == 0 else VARIANTS[::-1]):
                out = Path(tmp) / f"{v}-{rep}"
                cmd = [sys.executable, __file__, "--scenes", str(args.scenes), "--views", str(args.views),
                       "--child", v, str(shaders.get(v, "-")), str(out)]
                run = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
                if run.returncode != 0:
                    raise SystemExit(f"{v} failed:\n{run.stderr[-3000:]}")
                rows[v].append(json.loads(run.stdout.strip().splitlines()[-1]))
                print(f"  {v} {rep + 1}/{args.repeat}: colour {rows[v][-1]['colour_ms']:.0f} ms a view",
                      file=sys.stderr)
    base = rows["original"][0]["digest"]
    print(f"\n{args.scenes} scenes x {args.views} views, 640x480, 1 worker; load average {load:.2f} at the start, "
          f"{os.getloadavg()[0]:.2f} at the end; {len(os.sched_getaffinity(0))} CPUs; OSMesa")
    print("| variant | colour pass, ms a view (median) | against the original | rgb, depth, masks |")
    print("|---|---:|---:|---|")
    ref = statistics.median(r["colour_ms"] for r in rows["original"])
    for v in VARIANTS:
        ms = statistics.median(r["colour_ms"] for r in rows[v])
        same = all(r["digest"] == base for r in rows[v])
        print(f"| {v} | {ms:.0f} | {ref / ms:.2f}x | {'the same bytes' if same else 'CHANGED'} |")


if __name__ == "__main__":
    main()
