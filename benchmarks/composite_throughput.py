"""Composites per second at 640x480 with 3 to 5 instances, per blending mode, and
truncation samples per second, each end to end into shards (worker start-up
included), with plain renders measured in the same run as the reference.

    .venv/bin/python benchmarks/composite_throughput.py [--count 200] [--workers 2] [--gl osmesa]

Rows: renders (the demo recipe's renders part, the reference, 1.0x); composites
with every blending mode drawn at random, then with one mode each; truncation
of the renders into 256x256 windows keeping 40 to 60 % of the object.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=200, help="images per row")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--gl", default="osmesa")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    from pvnet_data import render_dataset
    from pvnet_data.spec import load_spec
    from pvnet_data.generation.truncation import TruncateSettings, truncate_dataset
    from renderers import RendererFactory

    factory = RendererFactory(args.gl, 1)
    recipe = REPO / "recipes" / "demo.yaml"
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)

        def timed(label, fn, n):
            t0 = time.perf_counter()
            fn()
            dt = time.perf_counter() - t0
            rows.append({"row": label, "images": n, "seconds": dt, "img_per_s": n / dt})
            print(f"  {label}: {n / dt:.1f} img/s", file=sys.stderr)

        shard = max(8, args.count // (4 * args.workers))
        base = [f"output.shard_size={shard}", f"renders.count={args.count}"]
        renders = load_spec(recipe, base + [f"output.dir={tmp / 'renders'}", "composites.count=0"])
        timed("renders (reference)", lambda: render_dataset(renders, factory, args.workers, progress=False),
              args.count)
        modes = [("all modes at random", "[none, gaussian, box, motion, poisson]"),
                 ("none", "[none]"), ("gaussian", "[gaussian]"), ("box", "[box]"), ("motion", "[motion]"),
                 ("poisson", "[poisson]")]
        for label, blending in modes:
            spec = load_spec(recipe, [f"output.shard_size={shard}", "renders.count=0",
                                      f"composites.count={args.count}", "composites.instances=[3, 5]",
                                      f"composites.blending={blending}",
                                      f"output.dir={tmp / ('c-' + label.split()[0])}"])
            timed(f"composites, 3-5 instances, {label}",
                  lambda spec=spec: render_dataset(spec, factory, args.workers, progress=False), args.count)
        settings = TruncateSettings(tmp / "renders", tmp / "trunc", (0.4, 0.6), (256, 256), shard_size=shard)
        timed("truncation of the renders, 256x256",
              lambda: truncate_dataset(settings, factory, args.workers, progress=False), args.count)
    ref = rows[0]["img_per_s"]
    print(f"{'row':<46} {'img/s':>7} {'x renders':>10}")
    for r in rows:
        r["ratio"] = r["img_per_s"] / ref
        print(f"{r['row']:<46} {r['img_per_s']:7.1f} {r['ratio']:10.2f}")
    print(f"({args.count} images of 640x480 per row, {args.workers} workers, {args.gl})")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
