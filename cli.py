"""The ``pvnet-data`` command: the composition root.

It parses arguments, builds the renderer factory from ``renderers/`` and hands
it to the library, and turns the library's user errors into one-line
messages. All the work happens in ``pvnet_data``; nothing here is needed to
use the library from Python.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path


def _workers(args) -> int:
    """``--workers`` (default: the CPU count); with more than one, the fork server
    that local workers come from is started now, so that its imports overlap
    this process's own (pvnet_data.generation.workers)."""
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers > 1 and getattr(args, "executor", "local") == "local":
        from pvnet_data.generation.workers import start_worker_server

        start_worker_server()
    return workers


def _render(args) -> int:
    workers = _workers(args)
    from pvnet_data import render_dataset
    from pvnet_data.spec import load_spec
    from pvnet_data.renderers import RendererFactory, default_gl

    spec = load_spec(args.spec, args.set)
    gl = args.gl or default_gl()
    factory = RendererFactory(gl, llvmpipe_threads=1)
    root = render_dataset(spec, factory, workers=workers, progress=not args.quiet, overwrite=args.overwrite, gl=gl,
                          executor=args.executor, ray_address=args.ray_address)
    made = f"{spec.renders.count * len(spec.objects)} renders"
    if spec.composites is not None:
        made += f", {spec.composites.count * len(spec.objects)} composites"
    print(f"wrote {root} ({made}); inspect it with `pvnet-data inspect {root}`")
    return 0


def _size(text: str):
    if text in ("source", "none"):
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 256x256, or 'source', got {text!r}")
    if w < 8 or h < 8:
        raise argparse.ArgumentTypeError(f"expected a size of at least 8x8, got {text!r}")
    return w, h


def _truncate(args) -> int:
    workers = _workers(args)
    from pvnet_data import TruncateSettings, read_manifest, truncate_dataset
    from pvnet_data.errors import PvnetDataError
    from pvnet_data.renderers import RendererFactory, default_gl

    lo, hi = args.visible
    if not 0.0 < lo <= hi <= 1.0:
        raise PvnetDataError(f"--visible: expected two fractions 0 < lo <= hi <= 1, got {lo} {hi}")
    src = Path(args.source).resolve()
    settings = TruncateSettings(source=src, out=Path(args.out), visible=(lo, hi), size=args.size, seed=args.seed,
                                shard_size=args.shard_size, image_format=args.image_format)
    gl = args.gl or default_gl()
    root = truncate_dataset(settings, RendererFactory(gl, llvmpipe_threads=1), workers=workers,
                            progress=not args.quiet, overwrite=args.overwrite, gl=gl)
    part = read_manifest(root).parts["truncated"]
    print(f"wrote {root}: {part.count} truncated samples from {part.planned} instances of {src}; "
          f"{part.skipped} skipped (could not keep {lo:g} to {hi:g} of the object in a window)")
    return 0


def _train(args) -> int:
    from pvnet_data.errors import PvnetDataError

    try:
        from pvnet_data.pvnet.train import resume, train_from_spec
    except ImportError as exc:
        raise PvnetDataError(f"training needs torch ({exc}); install it with `pip install -e '.[train]'` "
                             "(on a CPU-only machine: pip install torch==2.13.0 first)") from None
    options = {"epochs": args.epochs, "batch_size": args.batch_size, "workers": args.workers,
               "backbone_weights": args.backbone_weights, "steps_per_epoch": args.steps_per_epoch,
               "input_size": list(args.input_size)[::-1] if args.input_size else None}
    if args.resume:
        given = {**options, "spec": args.spec, "data": args.data, "val": args.val, "set": args.set,
                 "out": args.out if args.out and Path(args.out) != Path(args.resume) else None}
        resume(args.resume, given, device=args.device, progress=not args.quiet, compile=args.compile,
               prefetch_factor=args.prefetch_factor)
        return 0
    if not args.out:
        raise PvnetDataError("train: --out RUN is required (or --resume RUN)")
    out = train_from_spec(args.out, args.spec, args.set, args.data, args.val, options, device=args.device,
                          progress=not args.quiet, compile=args.compile, prefetch_factor=args.prefetch_factor)
    if int(os.environ.get("RANK", "0")) == 0:
        print(f"wrote {out} (model.pt, metrics.jsonl, loss.png)")
    return 0


def _evaluate(args) -> int:
    from pvnet_data.pvnet.evaluate import evaluate, format_table

    device = args.device or "cpu"
    out = Path(args.out or Path(args.model) / "eval")
    result = evaluate(args.model, [Path(p) for p in args.data], out, pnp=args.pnp, device=device, limit=args.limit,
                      progress=not args.quiet)
    print(format_table(result))
    print(f"wrote {out}/results.json, results.csv, curves.png and result pictures")
    return 0


def _parse_K(text: str):
    import numpy as np

    from pvnet_data.errors import PvnetDataError

    path = Path(text)
    try:
        if path.is_file():
            values = [float(v) for v in path.read_text().replace(",", " ").replace("[", " ").replace("]", " ").split()]
        else:
            values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise PvnetDataError(f"--K: expected fx,fy,cx,cy, nine numbers, or a file of them, got {text!r}") from None
    if len(values) == 4:
        fx, fy, cx, cy = values
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    if len(values) == 9:
        return np.array(values).reshape(3, 3)
    raise PvnetDataError(f"--K: expected 4 (fx,fy,cx,cy) or 9 numbers, got {len(values)}")


def _predict(args) -> int:
    import json

    import cv2
    import numpy as np

    from pvnet_data.errors import PvnetDataError
    from pvnet_data.pvnet.checkpoint import load_model
    from pvnet_data.pvnet.evaluate import draw_poses
    from pvnet_data.pvnet.predict import predict_poses

    device = args.device or "cpu"
    model, classes = load_model(args.model, device)
    K = _parse_K(args.K)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    corners = {}
    settings = Path(args.model) / "settings.json"
    if settings.is_file():
        from pvnet_data import open_dataset

        for d in json.loads(settings.read_text())["data"]:
            for oid, info in open_dataset(d).objects.items():
                corners.setdefault(oid, info["corners_3d"])
    results = []
    for image_path in args.images:
        bgr = cv2.imread(image_path, cv2.IMREAD_COLOR)
        if bgr is None:
            raise PvnetDataError(f"{image_path}: cannot read this image (expected a jpg or png)")
        rgb = np.ascontiguousarray(bgr[..., ::-1])
        poses = predict_poses(model, classes, rgb, K, device, args.pnp)
        results.append({"image": image_path, "instances": [
            {"obj_id": p["obj_id"], "name": p["name"], "R": p["R"].tolist(), "t": p["t"].tolist(),
             "keypoints_2d": p["keypoints_2d"].tolist(), "pixels": p["pixels"]} for p in poses]})
        if corners:
            img = draw_poses(rgb, K, [(p["obj_id"], p["R"], p["t"]) for p in poses if p["obj_id"] in corners],
                             corners, (40, 90, 255))
            cv2.imwrite(str(out / (Path(image_path).stem + "_pose.png")), img[..., ::-1])
    (out / "poses.json").write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {out}/poses.json ({sum(len(r['instances']) for r in results)} poses in {len(results)} images)")
    return 0


def _import(args) -> int:
    workers = _workers(args)
    from pvnet_data import ImportSettings, import_dataset, read_manifest
    from pvnet_data.renderers import RendererFactory, default_gl

    layout = args.layout
    source = Path(args.source).resolve()
    if layout == "linemod" and (source / "model.ply").is_file() and (source / "rgb").is_dir():
        layout = "custom"  # clean-pvnet's custom layout
    settings = ImportSettings(layout=layout, source=source, out=Path(args.out), split=args.split,
                              scenes=tuple(args.scenes or ()), objects=tuple(args.objects or ()),
                              classes=tuple(args.classes or ()), shard_size=args.shard_size,
                              image_format=args.image_format, keypoints=args.keypoints,
                              pixel_convention=args.pixel_convention)
    gl = args.gl or default_gl()
    root = import_dataset(settings, RendererFactory(gl, llvmpipe_threads=1), workers=workers,
                          progress=not args.quiet, overwrite=args.overwrite, gl=gl)
    part = read_manifest(root).parts[args.split]
    print(f"wrote {root}/{args.split}: {part.count} real samples ({layout} layout); "
          f"open it with pvnet_data.open_dataset('{root}')")
    return 0


def _export(args) -> int:
    from pvnet_data import export_bop, export_clean_pvnet, export_linemod
    from pvnet_data.renderers import RendererFactory, default_gl

    progress = not args.quiet
    if args.format == "bop":
        gl = args.gl or default_gl()
        out = export_bop(args.dataset, args.out, RendererFactory(gl, llvmpipe_threads=1), split=args.split,
                         convention=args.pixel_convention, overwrite=args.overwrite, progress=progress)
    elif args.format == "clean-pvnet":
        out = export_clean_pvnet(args.dataset, args.out, obj_id=args.object, data_root=args.data_root,
                                 overwrite=args.overwrite, progress=progress)
    else:
        out = export_linemod(args.dataset, args.out, obj_id=args.object, cls=args.cls, split=args.split,
                             overwrite=args.overwrite, progress=progress)
    print(f"wrote {out} ({args.format})")
    return 0


def _stats(args) -> int:
    from pvnet_data import write_report

    page = write_report(args.dataset, args.out)
    print(f"wrote {page} (and stats.json, plots)")
    return 0


def _keypoints(args) -> int:
    import json

    import numpy as np

    from pvnet_data.assets.models import load_model

    model = load_model(args.model, args.units, keypoint_count=args.count, surface_samples=args.surface_samples)
    info = model.info
    if args.json:
        print(json.dumps(info.to_json(), indent=1))
        return 0
    print(f"{args.model}: {len(model.faces)} faces, diameter {info.diameter:.6f} m")
    print(f"bounding box min {np.round(info.bbox_min, 6).tolist()} size {np.round(info.bbox_size, 6).tolist()}")
    print(f"{args.count} FPS keypoints and the centre (metres, object frame):")
    for i, p in enumerate(info.keypoints_3d):
        tag = " (centre)" if i == len(info.keypoints_3d) - 1 else ""
        print(f"  {i}: {p[0]: .6f} {p[1]: .6f} {p[2]: .6f}{tag}")
    return 0


def _inspect(args) -> int:
    from pvnet_data import inspect_dataset

    print(inspect_dataset(args.dataset, verify=args.verify))
    return 0


def _preview(args) -> int:
    from pvnet_data import write_preview

    out = write_preview(args.dataset, args.out, count=args.count, columns=args.columns, seed=args.seed,
                        zoom=args.zoom)
    print(f"wrote {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pvnet-data", description="Training and test data for PVNet-style 6DoF pose "
                                "estimation: renders, keypoints, HDF5 shards.")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", help="render a data set from a spec file (resumable)")
    r.add_argument("spec", help="dataset spec file (YAML), e.g. recipes/demo.yaml")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a spec field, e.g. --set renders.count=100 (repeatable)")
    r.add_argument("--workers", type=int, default=None, help="worker processes (default: the CPU count)")
    r.add_argument("--gl", choices=["osmesa", "egl"], default=None,
                   help="OpenGL platform: osmesa (CPU) or egl (GPU); default: egl with an NVIDIA GPU, else osmesa")
    r.add_argument("--overwrite", action="store_true", help="replace an output made from another spec")
    r.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local: a process pool (default); ray: shards as tasks on a Ray cluster")
    r.add_argument("--ray-address", default=None,
                   help="the Ray cluster to join (e.g. auto, or HOST:6379); default: start a local Ray")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_render)

    t = sub.add_parser("truncate", help="a Truncation LINEMOD-style set: crops keeping part of each object")
    t.add_argument("source", help="data set folder or part to crop from (renders, composites, imported data)")
    t.add_argument("--out", required=True, help="folder of the truncated data set")
    t.add_argument("--visible", nargs=2, type=float, default=(0.4, 0.6), metavar=("LO", "HI"),
                   help="fraction of the object's whole projected area kept in the crop (default 0.4 0.6)")
    t.add_argument("--size", type=_size, default=(256, 256), help="crop size WIDTHxHEIGHT, or 'source' (default 256x256)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--shard-size", type=int, default=256)
    t.add_argument("--image-format", choices=["jpg", "png"], default="jpg")
    t.add_argument("--workers", type=int, default=None, help="worker processes (default: the CPU count)")
    t.add_argument("--gl", choices=["osmesa", "egl"], default=None)
    t.add_argument("--overwrite", action="store_true")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(func=_truncate)

    tr = sub.add_parser("train", help="train the bundled PVNet on data sets (resumable)")
    tr.add_argument("spec", nargs="?", help="spec file whose train: section and output to use")
    tr.add_argument("--data", nargs="+", help="data set folders or parts to train on (instead of a spec)")
    tr.add_argument("--val", nargs="+", help="held-out data sets to validate on")
    tr.add_argument("--out", help="run folder")
    tr.add_argument("--resume", metavar="RUN", help="continue the run in RUN after an interruption")
    tr.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a spec field, e.g. --set train.epochs=10")
    tr.add_argument("--epochs", type=int)
    tr.add_argument("--batch-size", type=int)
    tr.add_argument("--steps-per-epoch", type=int)
    tr.add_argument("--input-size", type=_size, help="training crop WIDTHxHEIGHT (multiples of 8)")
    tr.add_argument("--workers", type=int, help="DataLoader workers")
    tr.add_argument("--backbone-weights", help="torchvision ResNet-18 weights (a local .pth file)")
    tr.add_argument("--compile", action="store_true", help="train through torch.compile (a GPU run's speed-up)")
    tr.add_argument("--prefetch-factor", type=int, default=4, help="batches each DataLoader worker makes ahead")
    tr.add_argument("--device", help="cpu, cuda, cuda:1 (default: cuda when there is one)")
    tr.add_argument("--quiet", action="store_true")
    tr.set_defaults(func=_train)

    e = sub.add_parser("evaluate", help="poses and the paper's metrics of a trained run on data sets")
    e.add_argument("--model", required=True, help="run folder (or its model.pt)")
    e.add_argument("--data", nargs="+", required=True, help="data sets (or parts) to evaluate on")
    e.add_argument("--pnp", choices=["uncertainty", "epnp"], default="uncertainty")
    e.add_argument("--out", help="results folder (default RUN/eval)")
    e.add_argument("--limit", type=int, help="evaluate on the first N samples of each data set")
    e.add_argument("--device", help="cpu or cuda")
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=_evaluate)

    pr = sub.add_parser("predict", help="poses of the objects in images, as JSON and overlay pictures")
    pr.add_argument("--model", required=True, help="run folder (or its model.pt)")
    pr.add_argument("images", nargs="+", help="jpg or png images")
    pr.add_argument("--K", required=True, help="intrinsics: fx,fy,cx,cy, nine numbers, or a file of them")
    pr.add_argument("--pnp", choices=["uncertainty", "epnp"], default="uncertainty")
    pr.add_argument("--out", default="predictions")
    pr.add_argument("--device", help="cpu or cuda")
    pr.set_defaults(func=_predict)

    im = sub.add_parser("import", help="real data in: BOP, LINEMOD (clean-pvnet) or clean-pvnet's custom layout")
    im.add_argument("layout", choices=["bop", "linemod", "custom"],
                    help="bop; linemod (class folders with JPEGImages/, or a custom folder with model.ply)")
    im.add_argument("source", help="the data set folder")
    im.add_argument("--split", default="test", help="bop: train|val|test (or a prefix such as train_pbr); "
                    "linemod: train|test (its train.txt/test.txt)")
    im.add_argument("--out", required=True, help="folder of the imported data set")
    im.add_argument("--scenes", nargs="+", type=int, help="bop: scene ids to import (default all)")
    im.add_argument("--objects", nargs="+", type=int, help="bop: object ids to import; custom: the object's id")
    im.add_argument("--classes", nargs="+", help="linemod: class folders to import (default all)")
    im.add_argument("--keypoints", type=int, default=8, help="FPS keypoints per model")
    im.add_argument("--shard-size", type=int, default=256)
    im.add_argument("--image-format", choices=["auto", "png", "jpg"], default="auto",
                    help="how the shards store the colour images: auto (default) keeps JPEG files as they are "
                         "when every one is a JPEG, else png; a plain 8-bit RGB file already in the chosen format "
                         "is stored as it is, never decoded and encoded again")
    im.add_argument("--pixel-convention", choices=["corner", "opencv"], default="corner",
                    help="bop: where the data set's K puts pixel centres: corner (BOP's convention: principal point "
                         "from the top-left pixel's corner; default) or opencv (at integers, as ours)")
    im.add_argument("--workers", type=int, default=None)
    im.add_argument("--gl", choices=["osmesa", "egl"], default=None)
    im.add_argument("--overwrite", action="store_true")
    im.add_argument("--quiet", action="store_true")
    im.set_defaults(func=_import)

    ex = sub.add_parser("export", help="our data sets out: BOP, clean-pvnet's custom layout, or LINEMOD's")
    ex.add_argument("dataset", help="data set folder or part")
    ex.add_argument("--format", choices=["bop", "clean-pvnet", "linemod"], required=True,
                    help="bop: a BOP data set; clean-pvnet: its custom layout; linemod: LINEMOD as clean-pvnet ships it")
    ex.add_argument("--out", required=True)
    ex.add_argument("--split", default="train",
                    help="bop: the split folder (train, test, ...; test splits get the BOP 19/24 targets); "
                         "linemod: the split file (train or test)")
    ex.add_argument("--object", type=int, help="clean-pvnet, linemod: the object to export (default: the lowest id)")
    ex.add_argument("--class", dest="cls", help="linemod: the LINEMOD class to file it under (default: its name)")
    ex.add_argument("--data-root", default="data/custom",
                    help="clean-pvnet: where clean-pvnet will find the folder (paths in train.json start with it)")
    ex.add_argument("--pixel-convention", choices=["corner", "opencv"], default="corner",
                    help="bop: the convention of the written K: corner (BOP's renderers, BlenderProc: principal "
                         "point from the top-left pixel's corner, ours + 0.5; default) or opencv (as ours)")
    ex.add_argument("--gl", choices=["osmesa", "egl"], default=None, help="bop: OpenGL platform for the masks")
    ex.add_argument("--overwrite", action="store_true", help="replace an existing --out folder")
    ex.add_argument("--quiet", action="store_true")
    ex.set_defaults(func=_export)

    k = sub.add_parser("keypoints", help="model info and FPS keypoints of a mesh")
    k.add_argument("model", help="mesh file (.ply, .obj, .glb)")
    k.add_argument("--count", type=int, default=8, help="FPS keypoints (the centre is added)")
    k.add_argument("--units", choices=["m", "cm", "mm"], default="m", help="units of the mesh file")
    k.add_argument("--surface-samples", type=int, default=20000, help="surface points FPS chooses from")
    k.add_argument("--json", action="store_true", help="print the model info as JSON (metres)")
    k.set_defaults(func=_keypoints)

    i = sub.add_parser("inspect", help="summarize a data set: counts, objects, shards, sizes, spec hash")
    i.add_argument("dataset", help="data set folder or one part of it")
    i.add_argument("--verify", action="store_true", help="also check every shard's checksum")
    i.set_defaults(func=_inspect)

    st = sub.add_parser("stats", help="an HTML report with plots and a JSON of a data set's statistics")
    st.add_argument("dataset", help="data set folder or part")
    st.add_argument("--out", default="report", help="folder for index.html, stats.json and the plots")
    st.set_defaults(func=_stats)

    v = sub.add_parser("preview", help="contact sheet of samples with masks, keypoints and 3D boxes")
    v.add_argument("dataset", help="data set folder or one part of it")
    v.add_argument("--out", default="preview.png", help="PNG file to write")
    v.add_argument("--count", type=int, default=16, help="samples to show")
    v.add_argument("--columns", type=int, default=4)
    v.add_argument("--seed", type=int, default=0, help="which samples (random but reproducible)")
    v.add_argument("--zoom", action="store_true", help="cut each tile to the window around its instances")
    v.set_defaults(func=_preview)
    return p


def main(argv: list[str] | None = None) -> int:
    from pvnet_data.errors import PvnetDataError

    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
    # PyOpenGL says at INFO that its optional accelerator is not installed: nothing a user must act on.
    logging.getLogger("OpenGL").setLevel(logging.WARNING)
    try:
        return int(args.func(args) or 0)
    except PvnetDataError as exc:
        print(f"pvnet-data {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pvnet-data {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
