"""Images per second of the render job on a local Ray instance (2 workers) against
the local process pool (2 workers), measured in the same run on the demo recipe.

    .venv/bin/python benchmarks/ray_throughput.py [--count 600] [--workers 2]

"end to end" includes starting the workers (and, for Ray, the local Ray
instance); "steady" counts from the first finished shard.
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
    ap.add_argument("--count", type=int, default=600)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--gl", default="osmesa")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    import tqdm as _tqdm

    from pvnet_data import render_dataset
    from pvnet_data.spec import load_spec
    from pvnet_data.renderers import RendererFactory

    first = {}

    class Bar(_tqdm.tqdm):
        def update(self, n=1):
            first.setdefault("t", time.perf_counter())
            return super().update(n)

    _tqdm.tqdm = Bar
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for executor in ("local", "ray"):
            spec = load_spec(REPO / "recipes" / "demo.yaml",
                             [f"renders.count={args.count}", "composites.count=0", "output.shard_size=32",
                              f"output.dir={Path(tmp) / executor}"])
            first.clear()
            t0 = time.perf_counter()
            render_dataset(spec, RendererFactory(args.gl, 1), workers=args.workers, progress=True,
                           executor=executor)
            t1 = time.perf_counter()
            rows.append({"executor": executor, "workers": args.workers, "images": args.count,
                         "img_per_s": args.count / (t1 - t0),
                         "img_per_s_steady": (args.count - 32) / max(t1 - first.get("t", t0), 1e-9)})
    base = rows[0]
    for r in rows:
        print(f"{r['executor']:<6} {r['workers']} workers: {r['img_per_s']:6.1f} img/s end to end "
              f"({r['img_per_s'] / base['img_per_s']:.2f}x), {r['img_per_s_steady']:6.1f} img/s steady "
              f"({r['img_per_s_steady'] / base['img_per_s_steady']:.2f}x)")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
