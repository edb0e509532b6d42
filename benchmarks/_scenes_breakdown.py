"""Where a scene view's time goes: ``pvnet_data.render_dataset`` of the scenes
recipe in this process (1 worker, end to end into shards), with a timer on
each step a view takes, every time counted once (a step's time is its own,
without the steps it calls). Imported by ``benchmarks/scenes_plain_pyrender.py``
(``--breakdown``), not run on its own.

The steps, found by name and timed where they exist (so that the same code
times the pipeline before and after a change):

* **shadow maps**: pyrender's ``Renderer._shadow_mapping_pass`` (one per
  shadow-casting light, on every colour render unless the scene keeps them);
* **colour**: pyrender's forward pass with lighting (``_forward_pass``);
* **labels**: the forward pass of the instance ids (flags SEG);
* **silhouettes**: the depth-only passes of the targets' whole silhouettes,
  with the Python around them (``scenes.render_object`` or
  ``scenes.whole_silhouettes``, whichever the scenes module calls);
* **read-back**: reading pixels back (pyrender's ``read_color_buf``,
  ``read_depth_buf``, ``_read_main_framebuffer``, and the adapter's own readers);
* **uploads**: pyrender's ``_update_context`` (a scene's meshes and textures
  sent to OpenGL at its first view);
* **encoding**: ``store.shards.encode_image`` (the JPEG colour, the PNG mask);
* **shard writing**: the rest of ``write_shard`` (HDF5, the depth's gzip);
* **set-up**: ``SceneContext.setup`` (objects, physics, materials, lights);
* **other**: what is left of the wall time (annotations, pyrender's Python
  between passes, the job's planning and manifest).

Each GL pass ends in ``glFinish`` inside its timer, so that the rasterizer's
work is counted in the pass that asked for it, not in the read-back that
waits for it (this adds a wait per pass; no pixel changes).
"""

from __future__ import annotations

import time
from pathlib import Path

__all__ = ["breakdown", "plain_breakdown", "report_breakdown", "STEPS"]

STEPS = ("shadow maps", "colour", "labels", "silhouettes", "read-back", "uploads", "encoding", "shard writing",
         "set-up", "other")


class _Clock:
    """Exclusive times: a step's seconds without those of the steps it calls."""

    def __init__(self):
        self.seconds = {k: 0.0 for k in STEPS}
        self.stack: list[list] = []

    def wrap(self, fn, step, finish: bool = False, pick=None):
        clock = self

        def timed(*a, **k):
            name = pick(a, k) if pick is not None else step
            frame = [name, time.perf_counter(), 0.0]
            clock.stack.append(frame)
            try:
                out = fn(*a, **k)
                if finish:
                    from OpenGL import GL

                    GL.glFinish()
                return out
            finally:
                clock.stack.pop()
                dt = time.perf_counter() - frame[1]
                clock.seconds[name] += dt - frame[2]
                if clock.stack:
                    clock.stack[-1][2] += dt

        return timed


def _forward_step(a, k):
    import pyrender

    flags = a[2] if len(a) > 2 else k.get("flags")
    if flags & pyrender.RenderFlags.SEG:
        return "labels"
    if flags & pyrender.RenderFlags.DEPTH_ONLY:
        return "silhouettes"
    return "colour"


def _hooks():
    """(owner, attribute, step, finish, pick) for each step that exists in this code."""
    import pyrender.renderer as prr

    import pvnet_data.generation.executors as executors
    import pvnet_data.generation.scenes as scenes
    import pvnet_data.renderers.pyrender_adapter as adapter
    import pvnet_data.store.shards as shards

    R = prr.Renderer
    hooks = [(R, "_shadow_mapping_pass", "shadow maps", True, None), (R, "_forward_pass", None, True, _forward_step),
             (R, "read_color_buf", "read-back", False, None), (R, "read_depth_buf", "read-back", False, None),
             (R, "_read_main_framebuffer", "read-back", False, None), (R, "_update_context", "uploads", True, None),
             (shards, "encode_image", "encoding", False, None),
             (executors, "write_shard", "shard writing", False, None),
             (scenes.SceneContext, "setup", "set-up", False, None)]
    for name in ("render_object", "whole_silhouettes"):
        if hasattr(scenes, name):
            hooks.append((scenes, name, "silhouettes", False, None))
    for name in ("read_color", "read_depth", "read_ids"):
        if hasattr(adapter, name):
            hooks.append((adapter, name, "read-back", False, None))
    return hooks


def _pyrender_hooks():
    """The hooks of :func:`_hooks` that are pyrender's own (for a loop that has no pvnet-data)."""
    import pyrender.renderer as prr

    R = prr.Renderer
    return [(R, "_shadow_mapping_pass", "shadow maps", True, None), (R, "_forward_pass", None, True, _forward_step),
            (R, "read_color_buf", "read-back", False, None), (R, "read_depth_buf", "read-back", False, None),
            (R, "_read_main_framebuffer", "read-back", False, None), (R, "_update_context", "uploads", True, None)]


def plain_breakdown(loop, out_dir: Path) -> dict:
    """The steps' seconds of ``loop(out_dir)`` (the plain pyrender loop: it
    returns the views it wrote), pyrender's steps only; the rest, its
    encoding and files among it, is "other"."""
    import os

    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    clock = _Clock()
    saved = []
    for owner, attr, step, finish, pick in _pyrender_hooks():
        saved.append((owner, attr, getattr(owner, attr)))
        setattr(owner, attr, clock.wrap(saved[-1][2], step, finish, pick))
    try:
        t0 = time.perf_counter()
        views = loop(out_dir)
        total = time.perf_counter() - t0
    finally:
        for owner, attr, original in reversed(saved):
            setattr(owner, attr, original)
    seconds = dict(clock.seconds)
    seconds["other"] = total - sum(v for k, v in seconds.items() if k != "other")
    return {"total_s": total, "views": views, "seconds": seconds}


def breakdown(recipe: Path, overrides: list[str], gl: str, out_dir: Path) -> dict:
    """The steps' seconds of one ``render_dataset`` of ``recipe`` with
    ``overrides`` (1 worker, this process), and the views made."""
    from pvnet_data import open_dataset, render_dataset
    from pvnet_data.renderers import RendererFactory
    from pvnet_data.spec import load_spec

    spec = load_spec(recipe, [*overrides, f"output.dir={out_dir}"])
    factory = RendererFactory.for_spec(spec, gl, 1)
    factory().close()  # the OpenGL platform set before the hooks import pyrender
    clock = _Clock()
    saved = []
    for owner, attr, step, finish, pick in _hooks():
        original = getattr(owner, attr)
        saved.append((owner, attr, original))
        setattr(owner, attr, clock.wrap(original, step, finish, pick))
    try:
        t0 = time.perf_counter()
        root = render_dataset(spec, factory, workers=1, progress=False)
        total = time.perf_counter() - t0
    finally:
        for owner, attr, original in reversed(saved):
            setattr(owner, attr, original)
    views = len(open_dataset(Path(root) / "scenes", verify=False))
    seconds = dict(clock.seconds)
    seconds["other"] = total - sum(v for k, v in seconds.items() if k != "other")
    return {"total_s": total, "views": views, "seconds": seconds}


def report_breakdown(rows: dict) -> None:
    """``rows``: {label: [breakdown(), ...]} (repetitions), printed as ms a view (median)."""
    import statistics

    labels = list(rows)
    print(f"\nwhere a view's time goes, ms a view (median of {len(next(iter(rows.values())))}; "
          f"{next(iter(rows.values()))[0]['views']} views, 1 worker; ours end to end into shards, the plain loop "
          "into files)")
    print(f"{'step':<16}" + "".join(f"{label:>16}" for label in labels))
    for step in (*STEPS, "total"):
        cells = []
        for label in labels:
            per = [(r["total_s"] if step == "total" else r["seconds"][step]) / r["views"] for r in rows[label]]
            cells.append(f"{1e3 * statistics.median(per):16.1f}")
        print(f"{step:<16}" + "".join(cells))
    if "plain loop" in rows and "after" in rows:
        plain = statistics.median(r["total_s"] / r["views"] for r in rows["plain loop"])
        colour = statistics.median(r["seconds"]["colour"] / r["views"] for r in rows["after"])
        print(f"the plain loop's view over our colour pass (the same pass, pixel for pixel): {plain / colour:.2f}x, "
              "the most ours can be against the loop while its colour stays as it is")
