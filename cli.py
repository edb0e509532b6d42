"""The ``pvnet-data`` command: the composition root.

It parses arguments, builds the renderer factory from ``renderers/`` and hands
it to the library, and turns the library's user errors into one-line
messages. All the work happens in ``pvnet_data``; nothing here is needed to
use the library from Python.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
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

        start_worker_server(("pvnet_data.renderers",))  # the backends the command gives the workers
    return workers


def _int_in(lo: int | None = None, hi: int | None = None, bounds=None):
    """An argparse type: an integer in ``[lo, hi]`` (``bounds``: a spec model and
    field whose range to take, so an option checks what the spec field does)."""
    if bounds is not None:
        from pvnet_data.spec import field_range

        lo, hi = field_range(*bounds)

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            want = f"from {lo} to {hi}" if lo is not None and hi is not None else \
                (f">= {lo}" if lo is not None else f"<= {hi}")
            raise argparse.ArgumentTypeError(f"expected an integer {want}, got {value}")
        return value

    return parse


def _counted(n: int, noun: str, plural: str | None = None) -> str:
    """``1 shard``, ``2 shards``."""
    return f"{n} {noun if n == 1 else plural or noun + 's'}"


def _made_shards(root: Path) -> set:
    """The shards a data set folder's manifest records (empty when there is none)."""
    from pvnet_data import read_manifest

    try:
        manifest = read_manifest(root)
    except Exception:  # none yet, or not one of ours: render says why
        return set()
    return {(manifest.spec_hash, name, s.file, s.sha256) for name, part in manifest.parts.items()
            for s in part.shards}


def _render(args) -> int:
    import shlex

    workers = _workers(args)
    from pvnet_data import read_manifest, render_dataset
    from pvnet_data.errors import SpecError
    from pvnet_data.spec.overrides import override_of
    from pvnet_data.spec import load_spec
    from pvnet_data.renderers import RendererFactory, default_gl

    spec = load_spec(args.spec, args.set)
    before = _made_shards(Path(spec.output.dir))
    try:
        factory = RendererFactory.for_spec(spec, args.gl or default_gl(), llvmpipe_threads=1, workers=workers)
        root = render_dataset(spec, factory, workers=workers, progress=not args.quiet, overwrite=args.overwrite,
                              executor=args.executor, ray_address=args.ray_address)
    except SpecError as exc:  # a check after loading (the scenes' room, cycles.device): name the --set that set it
        item = override_of(exc.field, args.set) if exc.field and exc.file == spec.source else None
        if item is None:
            raise
        raise SpecError(None, f"--set {item}", f"{exc.message} (it sets {exc.field} of {spec.source})") from None
    parts = read_manifest(root).parts
    made = ", ".join((_counted(part.count, f"view of {name}", f"views of {name}") if part.kind == "scene"
                      else f"{part.count} {name}") + (f" ({part.skipped} skipped)" if part.skipped else "")
                     for name, part in parts.items())
    verb = "already complete, nothing to make:" if before and _made_shards(root) == before else "wrote"
    print(f"{verb} {root} ({made}); inspect it with `pvnet-data inspect {shlex.quote(str(root))}`")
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
    root = truncate_dataset(settings, RendererFactory(args.gl or default_gl(), llvmpipe_threads=1), workers=workers,
                            progress=not args.quiet, overwrite=args.overwrite)
    part = read_manifest(root).parts["truncated"]
    print(f"wrote {root}: {part.count} truncated samples from {part.planned} instances of {src}; "
          f"{part.skipped} skipped (no window keeps {lo:g} to {hi:g} of the object with some of it visible)")
    return 0


@contextlib.contextmanager
def _needs_torch(what: str):
    """Around the imports of a command that needs the bundled PVNet: without torch
    (the train extra), a one-line error saying that ``what`` needs it and how to
    install it, instead of an ImportError."""
    from pvnet_data.errors import PvnetDataError

    try:
        yield
    except ImportError as exc:
        raise PvnetDataError(f"{what} needs torch ({exc}); install it with `pip install -e '.[train]'` "
                             "(on a CPU-only machine: pip install torch==2.13.0 first)") from None


def _train_input_size(text: str | None) -> list[int] | None:
    """``--input-size WIDTHxHEIGHT`` as train's ``[height, width]`` (None: not given)."""
    import re

    from pvnet_data.errors import PvnetDataError

    if text is None:
        return None
    size = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    w, h = (int(size[1]), int(size[2])) if size else (0, 0)
    if min(w, h) < 32 or w % 8 or h % 8:
        why = (" ('source' is for truncate: a training batch needs crops of one size)"
               if text.strip().lower() in ("source", "none") else "")
        raise PvnetDataError("--input-size: training crops are one fixed size: expected WIDTHxHEIGHT, each a "
                             f"multiple of 8 and at least 32, such as 256x256, got {text!r}{why}")
    return [h, w]


def _train(args) -> int:
    from pvnet_data.errors import PvnetDataError

    with _needs_torch("training"):
        from pvnet_data.pvnet.device import resolve_device
        from pvnet_data.pvnet.train import RunFinished, resume, train_from_spec
    if args.device:
        resolve_device(args.device)  # before anything is read or written
    input_size = _train_input_size(args.input_size)
    if args.prefetch_factor < 1:
        raise PvnetDataError(f"--prefetch-factor: expected an integer >= 1 (batches each DataLoader worker makes "
                             f"ahead), got {args.prefetch_factor}")
    options = {"epochs": args.epochs, "batch_size": args.batch_size, "workers": args.workers,
               "backbone_weights": args.backbone_weights, "steps_per_epoch": args.steps_per_epoch,
               "input_size": input_size}
    main_process = int(os.environ.get("RANK", "0")) == 0
    try:
        if args.resume:
            given = {**options, "spec": args.spec, "data": args.data, "val": args.val, "set": args.set,
                     "out": args.out if args.out and Path(args.out) != Path(args.resume) else None}
            out = resume(args.resume, given, device=args.device, progress=not args.quiet, compile=args.compile,
                         prefetch_factor=args.prefetch_factor)
        else:
            if not args.out:
                raise PvnetDataError("--out RUN is required: the run folder to make (or --resume RUN to continue one)")
            out = train_from_spec(args.out, args.spec, args.set, args.data, args.val, options, device=args.device,
                                  progress=not args.quiet, compile=args.compile,
                                  prefetch_factor=args.prefetch_factor)
    except RunFinished as done:
        if main_process:
            print(done)
        return 0
    if main_process:
        print(f"wrote {out} (model.pt, metrics.jsonl, loss.png)")
    return 0


def _evaluate(args) -> int:
    from pvnet_data.errors import PvnetDataError

    with _needs_torch("evaluate"):
        from pvnet_data.pvnet.device import resolve_device
        from pvnet_data.pvnet.evaluate import evaluate, format_table
    device = resolve_device(args.device, default="cpu")
    if args.limit is not None and args.limit < 1:
        raise PvnetDataError(f"--limit: expected a number of samples >= 1, got {args.limit}")
    model = Path(args.model)
    out = Path(args.out) if args.out else (model.parent if model.is_file() else model) / "eval"
    result = evaluate(args.model, [Path(p) for p in args.data], out, pnp=args.pnp, device=device, limit=args.limit,
                      progress=not args.quiet, overwrite=args.overwrite,
                      allow_other_objects=args.allow_other_objects)
    print(format_table(result))
    print(f"wrote {out}/results.json, results.csv, curves.png and result pictures")
    return 0


def _parse_K(text: str):
    import re

    import numpy as np

    from pvnet_data.errors import PvnetDataError

    path = Path(text)
    try:
        if path.is_file():
            values = [float(v) for v in path.read_text().replace(",", " ").replace("[", " ").replace("]", " ").split()]
        else:
            values = [float(v) for v in text.replace(",", " ").split()]
    except OSError as exc:
        raise PvnetDataError(f"--K {text}: cannot read this file ({exc.strerror})") from None
    except ValueError:
        hint = " (no such file)" if not path.is_file() and re.search(r"[A-DF-Za-df-z_/\\]", text) else ""
        raise PvnetDataError(f"--K: expected fx,fy,cx,cy, nine numbers, or a file of them, got {text!r}{hint}") \
            from None
    if len(values) == 4:
        fx, fy, cx, cy = values
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    elif len(values) == 9:
        K = np.array(values).reshape(3, 3)
    else:
        raise PvnetDataError(f"--K: expected 4 (fx,fy,cx,cy) or 9 numbers, got {len(values)}")
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or K[1, 0] != 0 or K[2].tolist() != [0, 0, 1]:
        raise PvnetDataError("--K: expected positive focal lengths in pixels and the matrix "
                             f"[[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    return K


def _read_rgb(image_path: str):
    """The image as RGB; a damaged or unreadable file is an error naming it, and
    OpenCV prints no warning of its own (pvnet_data.store.images)."""
    import cv2
    import numpy as np

    from pvnet_data.errors import PvnetDataError
    from pvnet_data.store.images import read_image_file

    path = Path(image_path)
    if not path.is_file():
        raise PvnetDataError(f"{image_path}: cannot read this image: "
                             f"{'a folder' if path.is_dir() else 'no such file'} (expected a jpg or png file)")
    return np.ascontiguousarray(read_image_file(path, cv2.IMREAD_COLOR)[..., ::-1])


def _training_boxes(model_path: Path, classes) -> dict:
    """The 3D box corners of the model's objects, for the pose pictures, from the
    data sets the run was trained on (its settings.json); empty where the run has
    no settings or its data sets are gone, with a note on stderr saying why. The
    poses need no data set; only the pictures' 3D boxes do."""
    import json

    from pvnet_data.errors import PvnetDataError
    from pvnet_data.pvnet.objects import training_boxes

    settings = (model_path if model_path.is_dir() else model_path.parent) / "settings.json"
    if not settings.is_file():
        return {}
    try:
        data_sets = json.loads(settings.read_text())["data"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise PvnetDataError(f"{settings}: not the settings of a pvnet-data run ({type(exc).__name__}: {exc})") \
            from None
    try:
        corners, notes = training_boxes(classes, data_sets)
    except PvnetDataError as exc:
        corners, notes = {}, [f"no pose pictures: the objects' 3D boxes come from the data sets in {settings}, "
                              f"and {exc}"]
    for note in notes:
        print(f"pvnet-data predict: note: {note}", file=sys.stderr)
    return corners


def _pose_record(image_path: str, poses: list) -> dict:
    """One image's entry of poses.json: its instances' poses, as JSON."""
    return {"image": image_path, "instances": [
        {"obj_id": p["obj_id"], "name": p["name"], "R": p["R"].tolist(), "t": p["t"].tolist(),
         "keypoints_2d": p["keypoints_2d"].tolist(), "pixels": p["pixels"]} for p in poses]}


def _write_pose_picture(picture: Path, shown_as: Path, rgb, K, poses: list, corners: dict) -> None:
    """The image with the 3D boxes of its poses drawn on it, written to ``picture``
    (``shown_as``: its name in an error, where it will be once the output is in
    place). Called by _predict only, after its torch guard."""
    import cv2

    from pvnet_data.errors import PvnetDataError
    from pvnet_data.pvnet.evaluate import draw_poses

    img = draw_poses(rgb, K, [(p["obj_id"], p["R"], p["t"]) for p in poses if p["obj_id"] in corners],
                     corners, (40, 90, 255))
    if not cv2.imwrite(str(picture), img[..., ::-1]):
        raise PvnetDataError(f"{shown_as}: cannot write this picture")


def _predict(args) -> int:
    with _needs_torch("predict"):
        from pvnet_data.pvnet.checkpoint import load_model
        from pvnet_data.pvnet.device import resolve_device
        from pvnet_data.pvnet.evaluate import draw_poses  # noqa: F401 (_write_pose_picture's, checked here)
        from pvnet_data.pvnet.predict import predict_poses
    from pvnet_data.store.files import write_json_atomic
    from pvnet_data.store.outputs import staged_output

    # Everything is checked before --out is made: the device, K, every image, the model.
    device = resolve_device(args.device, default="cpu")
    K = _parse_K(args.K)
    for image_path in args.images:
        _read_rgb(image_path)
    model_path = Path(args.model)
    model, classes = load_model(args.model, device)
    corners = _training_boxes(model_path, classes)
    out = Path(args.out)
    model_file = model_path if model_path.is_file() else model_path / "model.pt"
    results = []
    with staged_output(out, args.overwrite, [model_file, *args.images], kind="predictions") as tmp:
        for image_path in args.images:
            rgb = _read_rgb(image_path)
            poses = predict_poses(model, classes, rgb, K, device, args.pnp)
            results.append(_pose_record(image_path, poses))
            if corners:
                name = Path(image_path).stem + "_pose.png"
                _write_pose_picture(tmp / name, out / name, rgb, K, poses, corners)
        write_json_atomic(tmp / "poses.json", results)
    poses = sum(len(r["instances"]) for r in results)
    print(f"wrote {out}/poses.json ({_counted(poses, 'pose')} in {_counted(len(results), 'image')})")
    return 0


def _install_cycles(args) -> int:
    from pvnet_data.renderers.cycles_env import ENV_VAR, install

    python = install(Path(args.dir) if args.dir else None, wheel=args.wheel, base_python=args.python)
    hint = f"; set {ENV_VAR}={python} to use it" if args.dir else ""
    print(f"Blender's Python for renders.renderer: cycles is {python}{hint}")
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
                              pixel_convention=args.pixel_convention,
                              models=str(Path(args.models).resolve()) if args.models else None)
    root = import_dataset(settings, RendererFactory(args.gl or default_gl(), llvmpipe_threads=1), workers=workers,
                          progress=not args.quiet, overwrite=args.overwrite)
    manifest = read_manifest(root)
    split = manifest.source["split"]  # the split --split auto chose
    part = manifest.parts[split]
    print(f"wrote {root}/{split}: {part.count} real samples ({layout} layout); "
          f"open it with pvnet_data.open_dataset({str(root)!r})")
    return 0


def _export(args) -> int:
    from pvnet_data import export_bop, export_clean_pvnet, export_linemod
    from pvnet_data.renderers import RendererFactory, default_gl

    progress = not args.quiet
    _check_2d_options(args)
    if args.xyz and args.format not in ("bop", "bop-webdataset"):
        from pvnet_data.errors import PvnetDataError

        raise PvnetDataError(f"--xyz: object coordinates are written by --format bop and bop-webdataset only, "
                             f"not {args.format}")
    if args.format == "bop":
        gl = args.gl or default_gl()
        out = export_bop(args.dataset, args.out, RendererFactory(gl, llvmpipe_threads=1), split=args.split,
                         convention=args.pixel_convention, overwrite=args.overwrite, progress=progress,
                         xyz=args.xyz)
    elif args.format == "bop-webdataset":
        from pvnet_data.formats.bop_webdataset import export_bop_webdataset

        workers, factory = _workers(args), RendererFactory(args.gl or default_gl(), llvmpipe_threads=1)
        out = export_bop_webdataset(args.dataset, args.out, factory, split=args.split, maxcount=args.maxcount,
                                    seed=args.seed, convention=args.pixel_convention, xyz=args.xyz, workers=workers,
                                    overwrite=args.overwrite, progress=progress)
    elif args.format in ("coco", "yolo"):
        return _export_2d(args, progress)
    elif args.format == "clean-pvnet":
        out = export_clean_pvnet(args.dataset, args.out, obj_id=args.object, data_root=args.data_root,
                                 overwrite=args.overwrite, progress=progress)
    else:
        out = export_linemod(args.dataset, args.out, obj_id=args.object, cls=args.cls, split=args.split,
                             overwrite=args.overwrite, progress=progress)
    print(f"wrote {out} ({args.format})")
    return 0


#: The options of --format coco and yolo alone, with the formats that take them.
_OPTIONS_2D = {"bbox": ("--bbox", ("coco", "yolo")), "segmentation": ("--segmentation", ("coco",)),
               "task": ("--task", ("yolo",)), "min_visib": ("--min-visib", ("coco", "yolo"))}


def _check_2d_options(args) -> None:
    from pvnet_data.errors import PvnetDataError

    for key, (option, formats) in _OPTIONS_2D.items():
        if getattr(args, key) is not None and args.format not in formats:
            raise PvnetDataError(f"{option}: taken by --format {' and '.join(formats)} only, not {args.format}")
    if args.format == "yolo" and args.task == "segment" and args.bbox is not None:
        raise PvnetDataError("--bbox: --format yolo --task segment writes polygons, whose boxes Ultralytics takes "
                             "from the polygons (the visible pixels); leave --bbox out, or use --task detect")


def _export_2d(args, progress: bool) -> int:
    min_visib = 0.1 if args.min_visib is None else args.min_visib
    if args.format == "coco":
        from pvnet_data.formats.coco import export_coco

        done = export_coco(args.dataset, args.out, bbox=args.bbox or "amodal",
                           segmentation=args.segmentation or "rle", min_visib=min_visib, overwrite=args.overwrite,
                           progress=progress)
    else:
        from pvnet_data.formats.yolo import export_yolo

        done = export_yolo(args.dataset, args.out, task=args.task or "detect", bbox=args.bbox or "amodal",
                           min_visib=min_visib, overwrite=args.overwrite, progress=progress)
    print(f"wrote {Path(args.out).resolve()} ({args.format}): {done.summary()}")
    return 0


def _stats(args) -> int:
    from pvnet_data import write_report

    page = write_report(args.dataset, args.out, overwrite=args.overwrite)
    print(f"wrote {page} (and stats.json, plots)")
    return 0


def _keypoints(args) -> int:
    import json

    import numpy as np

    from pvnet_data.assets.models import UNIT_SCALE, load_model

    model = load_model(args.model, args.units, keypoint_count=args.count, surface_samples=args.surface_samples)
    info = model.info
    if args.json:
        print(json.dumps(info.to_json(), indent=1))
        return 0
    print(f"{args.model}: {len(model.faces)} faces, diameter {info.diameter:.6f} m (read with --units {args.units})")
    if not 0.001 <= info.diameter <= 10.0:
        raw = info.diameter / UNIT_SCALE[args.units]  # the diameter in the file's own numbers
        likely = min((u for u in UNIT_SCALE if u != args.units), key=lambda u: abs(math.log(raw * UNIT_SCALE[u] / 0.1)))
        hint = f"; if the file is in {likely}, pass --units {likely}" \
            if 0.001 <= raw * UNIT_SCALE[likely] <= 10.0 else ""
        print(f"pvnet-data keypoints: warning: a diameter of {info.diameter:.6g} m is implausible for an object "
              f"to pose{hint}", file=sys.stderr)
    print(f"bounding box min {np.round(info.bbox_min, 6).tolist()} size {np.round(info.bbox_size, 6).tolist()}")
    print(f"{args.count} FPS keypoints and the centre (metres, object frame):")
    for i, p in enumerate(info.keypoints_3d):
        tag = " (centre)" if i == len(info.keypoints_3d) - 1 else ""
        print(f"  {i}: {p[0]: .6f} {p[1]: .6f} {p[2]: .6f}{tag}")
    return 0


def _inspect(args) -> int:
    from pvnet_data.reports.inspect import summarize

    report, problems = summarize(args.dataset, verify=not args.quick)
    print(report, flush=True)
    for line in problems:
        print(f"pvnet-data inspect: error: {line}", file=sys.stderr)
    return 2 if problems else 0


def _preview(args) -> int:
    from pvnet_data import write_preview

    out = write_preview(args.dataset, args.out, count=args.count, columns=args.columns, seed=args.seed,
                        zoom=args.zoom, overwrite=args.overwrite)
    print(f"wrote {out}")
    return 0


# The arguments: one builder a command, which build_parser puts together in the order of
# `pvnet-data --help`, and before them the options several commands share, each written once.


def _add_workers(parser) -> None:
    """``--workers``: local worker processes (``_workers`` reads it)."""
    parser.add_argument("--workers", type=_int_in(1), default=None,
                        help=f"worker processes (default: the CPU count, {os.cpu_count() or 1} here)")


def _add_gl(parser, help: str) -> None:
    """``--gl``: the OpenGL platform of the command's renderer (default: ``renderers.default_gl``)."""
    parser.add_argument("--gl", choices=["osmesa", "egl"], default=None, help=help)


def _add_shard_size(parser) -> None:
    """``--shard-size``, in the range of the spec's output.shard_size."""
    from pvnet_data.spec import OutputSpec

    parser.add_argument("--shard-size", type=_int_in(bounds=(OutputSpec, "shard_size")), default=256,
                        help="samples per HDF5 shard (default: 256 samples)")


def _add_quiet(parser, help: str = "no progress bar (default: show one)") -> None:
    parser.add_argument("--quiet", action="store_true", help=help)


def _add_model(parser) -> None:
    """``--model RUN``: the trained run that evaluate and predict load."""
    parser.add_argument("--model", required=True, metavar="RUN",
                        help="run folder of pvnet-data train, or its model.pt (required)")


def _add_pnp(parser) -> None:
    parser.add_argument("--pnp", choices=["uncertainty", "epnp"], default="uncertainty",
                        help="PnP from the voted keypoints: uncertainty (the paper's, weighted by each keypoint's "
                             "covariance) or epnp (default: uncertainty)")


def _render_parser(sub) -> None:
    r = sub.add_parser("render", help="render a data set from a spec file (resumable)")
    r.add_argument("spec", help="dataset spec file (YAML), e.g. recipes/demo.yaml")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a spec field, e.g. --set renders.count=100 (repeatable; default: none)")
    _add_workers(r)
    _add_gl(r, "OpenGL platform: osmesa (CPU) or egl (GPU); default: egl with an NVIDIA GPU, else osmesa")
    r.add_argument("--overwrite", action="store_true",
                   help="replace a data set in output.dir made from another spec (default: refuse it; the same "
                        "spec resumes); only what pvnet-data wrote is replaced, never a folder holding other files")
    r.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local: a process pool (default); ray: shards as tasks on a Ray cluster")
    r.add_argument("--ray-address", default=None,
                   help="the Ray cluster to join (e.g. auto, or HOST:6379); default: start a local Ray")
    _add_quiet(r)
    r.set_defaults(func=_render)


def _truncate_parser(sub) -> None:
    t = sub.add_parser("truncate", help="a Truncation LINEMOD-style set: crops keeping part of each object")
    t.add_argument("source", help="data set folder or part to crop from (renders, composites, imported data)")
    t.add_argument("--out", required=True, help="folder of the truncated data set (required; never the source "
                   "nor inside it)")
    t.add_argument("--visible", nargs=2, type=float, default=(0.4, 0.6), metavar=("LO", "HI"),
                   help="fraction of the object's whole projected area kept in the crop (default 0.4 0.6)")
    t.add_argument("--size", type=_size, default=(256, 256),
                   help="crop size WIDTHxHEIGHT, or 'source' (default 256x256)")
    t.add_argument("--seed", type=_int_in(0), default=0, help="seed of the windows' placement (default: 0)")
    _add_shard_size(t)
    t.add_argument("--image-format", choices=["jpg", "png"], default="jpg",
                   help="how the shards store the crops' colour (default: jpg, quality 95)")
    _add_workers(t)
    _add_gl(t, "OpenGL platform for whole silhouettes: osmesa (CPU) or egl (GPU); default: egl with an NVIDIA GPU, "
               "else osmesa")
    t.add_argument("--overwrite", action="store_true",
                   help="replace a data set in --out made from another source or settings (default: refuse it; "
                        "the same command resumes)")
    _add_quiet(t)
    t.set_defaults(func=_truncate)


def _train_parser(sub) -> None:
    tr = sub.add_parser("train", help="train the bundled PVNet on data sets (resumable)",
                        description="Train the bundled PVNet. With a spec file, its train: section gives the "
                        "settings and data sets (parts of its output.dir); without one, --data gives the data sets "
                        "and each setting has the default of docs/training.md. Options override both.")
    tr.add_argument("spec", nargs="?", help="spec file (YAML) whose train: section and output.dir to use, e.g. "
                    "recipes/demo.yaml (default: none; then give --data)")
    tr.add_argument("--data", nargs="+", metavar="DATASET",
                    help="data set folders or parts to train on, without a spec file (e.g. out/duck/renders "
                         "out/duck/composites; default: none, required without a spec file)")
    tr.add_argument("--val", nargs="+", metavar="DATASET",
                    help="held-out data sets to validate on, without a spec file (default: none: no validation, "
                         "unless --set train.val_fraction=F holds out a share F of --data)")
    tr.add_argument("--out", metavar="RUN", help="the run folder to make (required unless --resume)")
    tr.add_argument("--resume", metavar="RUN",
                    help="continue the run in RUN from its last finished epoch, with its saved settings (only "
                         "--epochs, to train longer, and --workers may change; default: none, a new run)")
    tr.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a setting, VALUE as YAML (repeatable). With a spec file, any spec field: "
                         "--set train.epochs=10, --set output.dir=out/try (paths as in the file: relative to it, "
                         "output.dir to the working folder); without one, a train setting: --set train.lr=0.01 "
                         "or --set lr=0.01; an option of the same setting wins over --set (--epochs 1 with "
                         "--set train.epochs=10 trains 1 epoch) (default: none)")
    _train_setting_options(tr)
    tr.add_argument("--device", help="cpu, cuda or cuda:N (default: cuda when one is visible, else cpu; under "
                    "torchrun, each process's local GPU)")
    _add_quiet(tr, "no progress bars or validation lines on stderr (default: shown)")
    tr.set_defaults(func=_train)


def _train_setting_options(tr) -> None:
    """train's options of how it trains: each of the spec's train: settings it overrides, then --compile and
    --prefetch-factor, which no spec field has."""
    tr.add_argument("--epochs", type=int, metavar="N",
                    help="epochs to train (default: the spec's train.epochs, else 200)")
    tr.add_argument("--batch-size", type=int, metavar="N",
                    help="crops per optimizer step, per process under torchrun (default: the spec's "
                         "train.batch_size, else 32)")
    tr.add_argument("--steps-per-epoch", type=int, metavar="N",
                    help="batches per epoch (default: the spec's train.steps_per_epoch, else none: the whole "
                         "data set once)")
    tr.add_argument("--input-size", metavar="WIDTHxHEIGHT",
                    help="training crop size in pixels, each a multiple of 8 and at least 32 (default: the spec's "
                         "train.input_size, else 256x256)")
    tr.add_argument("--workers", type=int, metavar="N",
                    help="DataLoader worker processes; 0: load in the training process (default: the spec's "
                         "train.workers, else 2)")
    tr.add_argument("--backbone-weights", metavar="FILE",
                    help="torchvision ResNet-18 weights, a local .pth file (default: the spec's "
                         "train.backbone_weights, else none: train from scratch)")
    tr.add_argument("--compile", action="store_true",
                    help="train through torch.compile, a GPU run's speed-up (default: off)")
    tr.add_argument("--prefetch-factor", type=int, default=4, metavar="N",
                    help="batches each DataLoader worker makes ahead (default: 4)")


def _evaluate_parser(sub) -> None:
    e = sub.add_parser("evaluate", help="poses and the paper's metrics of a trained run on data sets")
    _add_model(e)
    e.add_argument("--data", nargs="+", required=True, metavar="DATASET",
                   help="data sets (or parts) to evaluate on (required)")
    _add_pnp(e)
    e.add_argument("--out", metavar="DIR", help="results folder (default: RUN/eval, beside the model.pt)")
    e.add_argument("--limit", type=int, metavar="N",
                   help="evaluate on the first N samples of each data set (default: all)")
    e.add_argument("--device", help="cpu, cuda or cuda:N (default: cpu)")
    e.add_argument("--overwrite", action="store_true",
                   help="replace an earlier evaluation in --out (default: refuse it, so evaluating a run again "
                        "into its RUN/eval needs --overwrite); a folder holding anything else is never replaced")
    e.add_argument("--allow-other-objects", action="store_true",
                   help="evaluate, with a warning, where an object id of the model names another object in a data "
                        "set (another mesh, told by its digest, diameter and surface: docs/training.md; default: "
                        "refuse it)")
    _add_quiet(e, "no progress bar (default: shown)")
    e.set_defaults(func=_evaluate)


def _predict_parser(sub) -> None:
    pr = sub.add_parser("predict", help="poses of the objects in images, as JSON and overlay pictures")
    _add_model(pr)
    pr.add_argument("images", nargs="+", metavar="IMAGE", help="jpg or png images (one or more; required)")
    pr.add_argument("--K", required=True,
                    help="camera intrinsics in pixels: fx,fy,cx,cy, nine numbers (the 3x3 K, row by row), or a "
                         "file of them (required)")
    _add_pnp(pr)
    pr.add_argument("--out", default="predictions", metavar="DIR",
                    help="folder for poses.json (poses in metres, object to camera) and IMAGE_pose.png pictures "
                         "(default: ./predictions)")
    pr.add_argument("--device", help="cpu, cuda or cuda:N (default: cpu)")
    pr.add_argument("--overwrite", action="store_true",
                    help="replace earlier predictions in --out (default: refuse them); a folder holding anything "
                         "else is never replaced")
    pr.set_defaults(func=_predict)


def _import_parser(sub) -> None:
    from pvnet_data.spec import KeypointSpec

    im = sub.add_parser("import", help="real data in: BOP, BOP-webdataset, LINEMOD (clean-pvnet) or clean-pvnet's "
                                       "custom layout")
    im.add_argument("layout", choices=["bop", "bop-webdataset", "linemod", "custom"],
                    help="bop; bop-webdataset (a folder of shard-NNNNNN.tar: ours, train_pbr_web, MegaPose); "
                         "linemod (class folders with JPEGImages/; a folder with model.ply and rgb/ is read "
                         "as custom); custom (clean-pvnet's custom layout)")
    im.add_argument("source", help="the data set folder")
    im.add_argument("--split", default="auto",
                    help="the split to import, and the name of the part it becomes (default: auto, the only split "
                         "the source has; with several, the error names them). bop: a split folder: train, val, "
                         "test, train_pbr, ... (test also takes a lone test_*/ such as test_primesense); linemod: "
                         "a split file of every class folder, train or test (train.txt, test.txt); custom: "
                         "{split}.txt selects the images when present, else all are taken (auto without split "
                         "files: all, as train)")
    im.add_argument("--out", required=True, help="folder of the imported data set (required)")
    im.add_argument("--scenes", nargs="+", type=int, help="bop: scene ids to import (default: all)")
    im.add_argument("--objects", nargs="+", type=int,
                    help="bop: object ids to import (default: all); custom: the object's id (default: 1)")
    im.add_argument("--classes", nargs="+", help="linemod: class folders to import (default: all)")
    im.add_argument("--models",
                    help="bop-webdataset: the folder holding BOP's models/ (obj_XXXXXX.ply in mm, models_info.json); "
                         "default: models/ beside the shards, else in the folder above them; the MegaPose shards "
                         "have none")
    im.add_argument("--keypoints", type=_int_in(bounds=(KeypointSpec, "count")), default=8,
                    help="FPS keypoints per model, 1 to 64, the centre added after them (default: 8)")
    _add_shard_size(im)
    im.add_argument("--image-format", choices=["auto", "png", "jpg"], default="auto",
                    help="how the shards store the colour images: auto (default) keeps JPEG files as they are "
                         "when every one is a JPEG, else png; a plain 8-bit RGB file already in the chosen format "
                         "is stored as it is, never decoded and encoded again")
    im.add_argument("--pixel-convention", choices=["corner", "opencv"], default="corner",
                    help="bop: where the data set's K puts pixel centres: corner (BOP's convention: principal point "
                         "from the top-left pixel's corner; default) or opencv (at integers, as ours)")
    _add_workers(im)
    _add_gl(im, "OpenGL platform for the whole silhouettes a layout lacks (LINEMOD's, clean-pvnet's, BOP without "
                "scene_gt_info.json): osmesa (CPU) or egl (GPU); default: PYOPENGL_PLATFORM when set, else egl "
                "with an NVIDIA GPU, else osmesa")
    im.add_argument("--overwrite", action="store_true",
                    help="replace a data set in --out imported from another source or with other options "
                         "(default: refuse it; the same import resumes); only what pvnet-data wrote is replaced")
    _add_quiet(im)
    im.set_defaults(func=_import)


def _export_parser(sub) -> None:
    ex = sub.add_parser("export", help="our data sets out: BOP, clean-pvnet's custom layout, or LINEMOD's")
    ex.add_argument("dataset", help="data set folder or part")
    ex.add_argument("--format", choices=["bop", "bop-webdataset", "clean-pvnet", "linemod", "coco", "yolo"],
                    required=True,
                    help="bop: a BOP data set; bop-webdataset: BOP's streaming tar shards (bop_toolkit's "
                         "bop_webdataset.py); clean-pvnet: its custom layout; linemod: LINEMOD as clean-pvnet ships "
                         "it; coco: one annotations.json and images/ for 2D detectors (pycocotools, Detectron2, "
                         "mmdet); yolo: Ultralytics' images/, labels/ and data.yaml (required)")
    ex.add_argument("--out", required=True,
                    help="folder to write (required); never the data set nor inside it")
    ex.add_argument("--split", default="train",
                    help="bop: the split folder (default: train; test splits also get the BOP 19/24 targets); "
                         "linemod: the split file, train or test (default: train); import's --split auto finds it")
    ex.add_argument("--object", type=int,
                    help="clean-pvnet, linemod: the object id to export (default: the lowest id)")
    ex.add_argument("--class", dest="cls",
                    help="linemod: which of the 13 LINEMOD classes clean-pvnet's code knows (ape, benchvise, cam, "
                         "can, cat, driller, duck, eggbox, glue, holepuncher, iron, lamp, phone) to file the object "
                         "under (default: the object's name)")
    ex.add_argument("--data-root", default="data/custom",
                    help="clean-pvnet: where clean-pvnet will find the folder; paths in train.json start with it "
                         "(default: data/custom)")
    ex.add_argument("--pixel-convention", choices=["corner", "opencv"], default="corner",
                    help="bop: the convention of the written K: corner (BOP's renderers, BlenderProc: principal "
                         "point from the top-left pixel's corner, ours + 0.5; default) or opencv (as ours)")
    _add_gl(ex, "bop, bop-webdataset: OpenGL platform for the masks: osmesa (CPU) or egl (GPU); default: "
                "PYOPENGL_PLATFORM when set, else egl with an NVIDIA GPU, else osmesa")
    _export_bop_options(ex)
    ex.add_argument("--overwrite", action="store_true",
                    help="replace an earlier export of pvnet-data in --out whole (default: refuse it); a folder "
                         "holding anything pvnet-data did not write is never replaced")
    _export_2d_options(ex)
    _add_quiet(ex)
    ex.set_defaults(func=_export)


def _export_bop_options(ex) -> None:
    """export's options of --format bop and bop-webdataset alone."""
    ex.add_argument("--xyz", action="store_true",
                    help="bop: also GDRNPP's object coordinates, SPLIT/xyz_crop/SCENE/IM_GT-xyz.pkl, and "
                         "models/fps_points.pkl; bop-webdataset: KEY.xyz.npz in the shards and models/fps_points.pkl "
                         "(default: neither)")
    ex.add_argument("--maxcount", type=_int_in(1), default=1000,
                    help="bop-webdataset: images per shard, at most (default: 1000, as bop_toolkit's converter)")
    ex.add_argument("--seed", type=int, default=0,
                    help="bop-webdataset: seed of the images' shuffle before sharding, as bop_toolkit's converter "
                         "shuffles (default: 0)")
    ex.add_argument("--workers", type=_int_in(1), default=None,
                    help=f"bop-webdataset: worker processes, each with its own renderer; the shards' bytes do not "
                         f"depend on it (default: the CPU count, {os.cpu_count() or 1} here)")


def _export_2d_options(ex) -> None:
    """export's options of --format coco and yolo alone (``_OPTIONS_2D``, checked by ``_check_2d_options``)."""
    ex.add_argument("--bbox", choices=["amodal", "modal"], default=None,
                    help="coco, yolo --task detect: amodal (the whole silhouette's box, clipped to the image; "
                         "default, as bop_toolkit's calc_gt_coco.py) or modal (the visible pixels' box)")
    ex.add_argument("--segmentation", choices=["rle", "polygon"], default=None,
                    help="coco: the visible mask as compressed RLE (default; Detectron2: INPUT.MASK_FORMAT bitmask) "
                         "or polygons (holes joined in by cuts)")
    ex.add_argument("--task", choices=["detect", "segment"], default=None,
                    help="yolo: detect (class and box per line; default) or segment (class and polygon)")
    ex.add_argument("--min-visib", type=float, default=None,
                    help="coco, yolo: leave out instances whose visible fraction is below this, counted in the "
                         "summary (default: 0.1, calc_gt_coco.py's ignore threshold); instances with no visible "
                         "pixel are always left out")


def _keypoints_parser(sub) -> None:
    from pvnet_data.spec import KeypointSpec

    k = sub.add_parser("keypoints", help="model info and FPS keypoints of a mesh")
    k.add_argument("model", help="mesh file (.ply, .obj, .glb)")
    k.add_argument("--count", type=_int_in(bounds=(KeypointSpec, "count")), default=8,
                   help="FPS keypoints, 1 to 64; the centre is added after them (default: 8)")
    k.add_argument("--units", choices=["m", "cm", "mm"], default="m",
                   help="units of the mesh file (default: m; LINEMOD's and BOP's .ply files are in mm)")
    k.add_argument("--surface-samples", type=_int_in(bounds=(KeypointSpec, "surface_samples")), default=20000,
                   help="surface points FPS chooses from (default: 20000)")
    k.add_argument("--json", action="store_true", help="print the model info as JSON, in metres (default: text)")
    k.set_defaults(func=_keypoints)


def _inspect_parser(sub) -> None:
    i = sub.add_parser("inspect", help="summarize a data set: counts, objects, shards, sizes, spec hash")
    i.add_argument("dataset", help="data set folder or one part of it")
    check = i.add_mutually_exclusive_group()
    check.add_argument("--quick", action="store_true",
                       help="skip comparing every shard with its checksum (default: compare them all; exit 2 when "
                            "one is damaged or unreadable)")
    check.add_argument("--verify", action="store_true",
                       help="compare every shard with its checksum (the default now; kept for scripts)")
    i.set_defaults(func=_inspect)


def _stats_parser(sub) -> None:
    st = sub.add_parser("stats", help="an HTML report with plots and a JSON of a data set's statistics")
    st.add_argument("dataset", help="data set folder or part")
    st.add_argument("--out", default="report",
                    help="folder for index.html, stats.json and the plots (default: ./report)")
    st.add_argument("--overwrite", action="store_true",
                    help="replace an earlier report in --out (default: refuse it); a folder holding anything else "
                         "is never replaced")
    st.set_defaults(func=_stats)


def _preview_parser(sub) -> None:
    v = sub.add_parser("preview", help="contact sheet of samples with masks, keypoints and 3D boxes")
    v.add_argument("dataset", help="data set folder or one part of it")
    v.add_argument("--out", default="preview.png", help="PNG file to write (default: ./preview.png)")
    v.add_argument("--count", type=_int_in(1, 1024), default=16, help="samples to show, 1 to 1024 (default: 16)")
    v.add_argument("--columns", type=_int_in(1, 64), default=4, help="tiles per row (default: 4)")
    v.add_argument("--seed", type=_int_in(0), default=0, help="which samples (random but reproducible; default: 0)")
    v.add_argument("--zoom", action="store_true",
                   help="cut each tile to the window around its instances (default: whole images)")
    v.add_argument("--overwrite", action="store_true",
                   help="replace an earlier preview at --out (default: refuse it); any other file is never "
                        "replaced")
    v.set_defaults(func=_preview)


def _install_cycles_parser(sub) -> None:
    c = sub.add_parser("install-cycles", help="set up Blender (bpy 5.0.1, numpy<2) in an environment of its own for "
                                              "renders.renderer: cycles")
    c.add_argument("--dir", help="where to make the environment (default: ~/.cache/pvnet-data/blender-5.0.1; "
                                 "elsewhere, point $PVNET_DATA_BLENDER_PYTHON at its bin/python)")
    c.add_argument("--wheel", help="a downloaded bpy wheel to install (default: bpy==5.0.1 from PyPI)")
    c.add_argument("--python", help="the Python 3.11 to make it with (default: this one)")
    c.set_defaults(func=_install_cycles)


#: The commands' argument builders, in the order `pvnet-data --help` lists them.
_COMMANDS = (_render_parser, _truncate_parser, _train_parser, _evaluate_parser, _predict_parser, _import_parser,
             _export_parser, _keypoints_parser, _inspect_parser, _stats_parser, _preview_parser,
             _install_cycles_parser)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pvnet-data", description="Training and test data for PVNet-style 6DoF pose "
                                "estimation: renders, keypoints, HDF5 shards.")
    sub = p.add_subparsers(dest="command", required=True)
    for add_command in _COMMANDS:
        add_command(sub)
    return p


def _import_uninterrupted(*modules: str) -> None:
    """Import ``modules`` with Ctrl-C held back until they are loaded. trimesh
    imports its optional dependencies (SciPy among them) inside ``except
    BaseException``, so a Ctrl-C that lands while they load is swallowed there
    and the command runs on as if nothing was pressed (seen: a render
    interrupted in its first two seconds finished). Held back, it is raised
    the moment the imports end, as a KeyboardInterrupt of the command's own.
    (Blocking the signal would not do: another thread, OpenBLAS's, takes it.)"""
    import importlib
    import signal

    pressed = []
    try:
        previous = signal.signal(signal.SIGINT, lambda *_: pressed.append(True))
    except ValueError:  # not the main thread (main called from a thread): import as it comes
        previous = None
    try:
        for name in modules:
            importlib.import_module(name)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if pressed:
        raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    from pvnet_data.errors import PvnetDataError

    # OpenCV's own log lines ("[ WARN:0@2.2] global loadsave.cpp ...") never reach the user: every
    # failure they report is one of ours, named (set before cv2 loads, so workers inherit it).
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    try:
        args = build_parser().parse_args(argv)  # loads the spec module for the options' ranges
    except KeyboardInterrupt:
        print("pvnet-data: interrupted", file=sys.stderr)
        return 130
    logging.basicConfig(level=logging.INFO, format="%(levelname)s: %(message)s")
    # PyOpenGL says at INFO that its optional accelerator is not installed: nothing a user must act on.
    logging.getLogger("OpenGL").setLevel(logging.WARNING)
    try:
        _import_uninterrupted("trimesh")
        return int(args.func(args) or 0)
    except PvnetDataError as exc:
        print(f"pvnet-data {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pvnet-data {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `pvnet-data inspect DS | head -1`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that Python's final flush of stdout does not fail again
        return 141


if __name__ == "__main__":
    sys.exit(main())
