"""Exports per second, against the renders per second of the same run.

    .venv/bin/python benchmarks/export_throughput.py [--count 600] [--workers 2] [--gl osmesa] [--repeat 3]

Renders ``--count`` images of the demo recipe (``--workers`` workers, timed
end to end: the reference, 1.0x), then exports them, one format after the
other, each timed from the call to the finished folder (one process: the
exports write with a few threads): BOP (``export_bop``: rgb and depth PNGs,
``mask/`` and BOP's depth-tested ``mask_visib/`` per instance, rendered
again, and the JSON tables), clean-pvnet's custom layout and LINEMOD's layout
(the stored JPEG bytes copied, masks as PNGs). Each repetition renders and
exports afresh; the median over the repetitions is printed, each ratio
against the renders of its own repetition.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def export_rows(count: int, workers: int, gl: str, tmp: Path) -> list[dict]:
    from pvnet_data import export_bop, export_clean_pvnet, export_linemod, render_dataset
    from pvnet_data.spec import load_spec
    from renderers import RendererFactory

    factory = RendererFactory(gl, 1)
    spec = load_spec(REPO / "recipes" / "demo.yaml", [f"renders.count={count}", "composites.count=0",
                                                      f"output.dir={tmp / 'data'}"])
    rows = []

    def timed(label, fn):
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        rows.append({"row": label, "images": count, "seconds": dt, "img_per_s": count / dt})
        print(f"  {label}: {count / dt:.1f} img/s", file=sys.stderr)

    renders = tmp / "data" / "renders"
    timed(f"renders, {workers} workers (reference)", lambda: render_dataset(spec, factory, workers, progress=False))
    timed("export bop", lambda: export_bop(renders, tmp / "bop", factory, progress=False))
    timed("export clean-pvnet (custom)", lambda: export_clean_pvnet(renders, tmp / "custom", progress=False))
    timed("export linemod", lambda: export_linemod(renders, tmp / "linemod", cls="duck", progress=False))
    for r in rows:
        r["ratio"] = r["img_per_s"] / rows[0]["img_per_s"]
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=600)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--gl", default="osmesa")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        reps = [export_rows(args.count, args.workers, args.gl, Path(tmp) / f"rep-{k}") for k in range(args.repeat)]
    print(f"{'row':<36} {'img/s':>7} {'x renders':>10}  per repetition")
    out = []
    for k, first in enumerate(reps[0]):
        per = [rep[k] for rep in reps]
        row = {"row": first["row"], "images": first["images"],
               "img_per_s": statistics.median(p["img_per_s"] for p in per),
               "ratio": statistics.median(p["ratio"] for p in per), "repeats": per}
        out.append(row)
        print(f"{row['row']:<36} {row['img_per_s']:7.1f} {row['ratio']:10.2f}  "
              + ", ".join(f"{p['ratio']:.2f}" for p in per))
    print(f"({args.count} images of 640x480, demo recipe, {args.gl}; median of {args.repeat} repetitions)")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
