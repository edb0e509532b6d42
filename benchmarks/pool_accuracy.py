"""How close an instance-pool paste is to rendering the object at its new pose.

    .venv/bin/python benchmarks/pool_accuracy.py [--count 200] [--figure docs/images/pool_vs_render.jpg]

For ``--count`` pasted instances of the demo recipe (640x480, LINEMOD's K, the
composites' views and lights), each a pool entry turned to a random roll and a
random place in the middle 80 % of the image (composites use all of it, so
the largest turns, towards the corners, are left out here)
(``pvnet_data.generation.instance_pool.turn_camera``), the object is also
rendered afresh at the pasted pose, with the entry's lights turned with the
camera, and the two are compared inside the image: silhouette IoU and the
share of differing pixels that lie on the rendered silhouette's rim; depth on
the pixels both cover, away from the rim; colour on the pixels both cover,
away from the rim; the whole silhouette's pixel count (``px_count_all``,
which ``visib_fract`` divides by). Prints medians and worst cases; ``--figure``
writes a few examples side by side (pasted, rendered, 4x their difference). Also times
``turn_camera`` against the colour render it replaces, in the same run.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--gl", default="osmesa")
    ap.add_argument("--figure", type=Path, default=None)
    args = ap.parse_args()

    import cv2

    from pvnet_data.generation.composites import composite_context
    from pvnet_data.generation.instance_pool import turn_camera
    from pvnet_data.generation.sampling import Lighting, PointLight, pose_from_view
    from pvnet_data.generation.tiles import render_object
    from pvnet_data.renderers import RendererFactory
    from pvnet_data.spec import load_spec

    spec = load_spec(REPO / "recipes" / "demo.yaml", ["renders.count=0", "composites.pool={uses: 8, block: 64}"])
    ctx = composite_context(spec, RendererFactory.for_spec(spec, args.gl, 1))
    model, K = ctx.models[0], np.asarray(spec.camera.K, np.float64)
    W, H = spec.camera.width, spec.camera.height
    vp, comp = spec.renders.viewpoints, spec.composites
    rng = np.random.default_rng(0)
    kernel = np.ones((3, 3), np.uint8)
    stats = {k: [] for k in ("iou", "off_rim", "depth_med", "depth_p95", "colour", "px_all")}
    examples, t_turn, t_render, refused = [], 0.0, 0.0, 0
    for k in range(args.count):
        entry = ctx.pool.entry(k // 32, model, k % 32)
        if entry is None:  # too near to tile: composites render such an instance afresh
            refused += 1
            continue
        inplane = float(rng.uniform(*vp.inplane_deg) + rng.uniform(*comp.inplane_deg))
        center = rng.uniform([0.1 * W, 0.1 * H], [0.9 * W, 0.9 * H])
        R, t = pose_from_view(entry.direction, inplane, entry.distance_m, model.info.center_3d, K, center)
        R_turn = R @ entry.R.T
        t0 = time.perf_counter()
        pasted = turn_camera(entry.rgb, entry.depth, K, R_turn, W, H, entry.extent)
        t1 = time.perf_counter()
        if pasted is None:  # a grazing turn: composites render such an instance afresh
            refused += 1
            continue
        lights = Lighting(tuple(PointLight(R_turn @ l.position_cam, l.color, l.intensity)
                                for l in entry.lighting.lights), entry.lighting.ambient)
        rendered = render_object(ctx.renderer, model, R, t, K, W, H, lights)
        t_turn, t_render = t_turn + t1 - t0, t_render + time.perf_counter() - t1
        full = {}
        for name, obj in (("pasted", pasted), ("rendered", rendered)):
            rgb, depth = np.zeros((H, W, 3), np.uint8), np.zeros((H, W), np.float32)
            obj.rgb.draw_into(rgb, 0, 0)
            obj.depth.draw_into(depth, 0, 0)
            full[name] = (rgb, depth)
        (a_rgb, a_z), (b_rgb, b_z) = full["pasted"], full["rendered"]
        a, b = a_z > 0, b_z > 0
        rim = (cv2.dilate(b.astype(np.uint8), kernel) - cv2.erode(b.astype(np.uint8), kernel)) > 0
        inner = a & b & ~((cv2.dilate(b.astype(np.uint8), kernel, iterations=2)
                           - cv2.erode(b.astype(np.uint8), kernel, iterations=2)) > 0)
        differ = a ^ b
        stats["iou"].append(np.count_nonzero(a & b) / max(1, np.count_nonzero(a | b)))
        stats["off_rim"].append(np.count_nonzero(differ & ~rim) / max(1, np.count_nonzero(b)))
        stats["px_all"].append(abs(pasted.px_count_all - rendered.px_count_all) / max(1, rendered.px_count_all))
        dz = np.abs(a_z[inner] - b_z[inner]) * 1000
        stats["depth_med"].append(float(np.median(dz)) if dz.size else 0.0)
        stats["depth_p95"].append(float(np.quantile(dz, 0.95)) if dz.size else 0.0)
        stats["colour"].append(float(np.abs(a_rgb[inner].astype(int) - b_rgb[inner]).mean()) if inner.any() else 0.0)
        if len(examples) < 4 and b.sum() > 3000:
            x, y, w, h = cv2.boundingRect(b.astype(np.uint8))
            crop = lambda im: im[max(0, y - 4):y + h + 4, max(0, x - 4):x + w + 4]  # noqa: E731
            diff = np.clip(np.abs(a_rgb.astype(int) - b_rgb) * 4, 0, 255).astype(np.uint8)
            row = [crop(a_rgb), crop(b_rgb), crop(diff)]
            size = (160, int(160 * row[0].shape[0] / row[0].shape[1]))
            examples.append(np.concatenate([cv2.resize(r, size, interpolation=cv2.INTER_NEAREST) for r in row], 1))
    s = {k: np.asarray(v) for k, v in stats.items()}
    done = args.count - refused
    print(f"{done} pasted instances against renders at the same pose and lights ({args.gl}; "
          f"{refused} refused and rendered afresh):")
    print(f"  silhouette IoU: median {np.median(s['iou']):.4f}, worst {s['iou'].min():.4f}")
    print(f"  differing pixels off the rendered rim, per rendered pixel: median {np.median(s['off_rim']):.5f}, "
          f"worst {s['off_rim'].max():.5f}")
    print(f"  whole silhouette (px_count_all, which visib_fract divides by): relative difference median "
          f"{np.median(s['px_all']):.4f}, worst {s['px_all'].max():.4f}")
    print(f"  depth, off the rim: median of medians {np.median(s['depth_med']):.3f} mm, "
          f"median of 95th percentiles {np.median(s['depth_p95']):.3f} mm, worst 95th {s['depth_p95'].max():.3f} mm")
    print(f"  colour, off the rim: mean abs difference median {np.median(s['colour']):.2f}, "
          f"worst {s['colour'].max():.2f} (of 255)")
    print(f"  time: turn_camera {t_turn / done * 1000:.2f} ms, the colour render it replaces "
          f"{t_render / done * 1000:.2f} ms (x{t_render / t_turn:.1f})")
    if args.figure and examples:
        width = max(e.shape[1] for e in examples)
        grid = np.concatenate([np.pad(e, ((0, 4), (0, width - e.shape[1]), (0, 0)), constant_values=255)
                               for e in examples], 0)
        args.figure.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(args.figure), grid[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
        print(f"wrote {args.figure} (each row: pasted, rendered, 4x |difference|)")


if __name__ == "__main__":
    main()
