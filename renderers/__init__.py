"""Offscreen renderers for pvnet-data, kept out of the library so that
``import pvnet_data`` never loads OpenGL.

:data:`BACKENDS` is the one registry of renderer backends by name (a spec's
``renders.renderer``: ``pyrender`` and ``cycles``): a backend is one entry here
(:class:`Backend`: how it is made, and its own settings from a spec) and one
name in ``pvnet_data.spec.RENDERERS``. ``create_renderer(gl, ...)``
returns a :class:`pvnet_data.generation.renderer.Renderer`; ``RendererFactory``
is the picklable form that worker processes call, made for a spec with
:meth:`RendererFactory.for_spec` (its backend and shading).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from pvnet_data.errors import MissingDependencyError, PvnetDataError

__all__ = ["BACKENDS", "GL_PLATFORMS", "Backend", "RendererFactory", "create_renderer", "default_gl"]

GL_PLATFORMS = ("osmesa", "egl")


def default_gl() -> str:
    """EGL where an NVIDIA GPU is present, else OSMesa (Mesa's software renderer)."""
    if os.environ.get("PYOPENGL_PLATFORM") in GL_PLATFORMS:
        return os.environ["PYOPENGL_PLATFORM"]
    return "egl" if Path("/dev/nvidia0").exists() else "osmesa"


def _prepare_environment(gl: str, llvmpipe_threads: int | None) -> None:
    """Set the OpenGL platform just before the first OpenGL import (never at import time)."""
    if gl not in GL_PLATFORMS:
        raise PvnetDataError(f"--gl: expected one of {', '.join(GL_PLATFORMS)}, got {gl!r}")
    current = os.environ.get("PYOPENGL_PLATFORM")
    import sys

    if "OpenGL" in sys.modules and current != gl:
        raise PvnetDataError(f"--gl {gl}: OpenGL was already loaded in this process for "
                             f"{current or 'the default platform'}; use one platform per process")
    os.environ["PYOPENGL_PLATFORM"] = gl
    # Mesa compiles shaders slowly without its on-disk cache (measured 16x slower
    # frames); make sure the cache folder is writable.
    if "MESA_SHADER_CACHE_DIR" not in os.environ:
        from pvnet_data.store.files import user_cache_dir

        cache = user_cache_dir("mesa")
        try:
            cache.mkdir(parents=True, exist_ok=True)
        except OSError:
            cache = Path("/tmp") / f"pvnet-data-mesa-{os.getuid()}"
            cache.mkdir(parents=True, exist_ok=True)
        os.environ["MESA_SHADER_CACHE_DIR"] = str(cache)
    if llvmpipe_threads is not None and "LP_NUM_THREADS" not in os.environ:
        os.environ["LP_NUM_THREADS"] = str(llvmpipe_threads)


def _pyrender(gl: str, shading: str, options=None):
    try:
        from .pyrender_renderer import PyrenderRenderer
    except ImportError as exc:
        raise MissingDependencyError(
            f"rendering needs pyrender and PyOpenGL>=3.1.5 ({exc}); install them with "
            "`pip install -e '.[render]' && pip install --no-deps pyrender==0.1.45` (see README)") from None
    return PyrenderRenderer(gl, shading)


def _no_options(spec, workers: int) -> None:
    """pyrender has no settings of its own in a spec."""
    return None


def _cycles(gl: str, shading: str, options=None):
    """Cycles colour (a Blender process) over pyrender's exact labels;
    ``options``: the spec's ``cycles:`` (a :class:`~pvnet_data.spec.cycles.CyclesSpec`,
    or its fields; None: its defaults)."""
    from pvnet_data.spec.cycles import CyclesSpec

    from .cycles_env import blender_python
    from .cycles_renderer import CyclesRenderer

    blender_python()  # a missing Blender says how to install it before any OpenGL is made
    settings = options if isinstance(options, CyclesSpec) else CyclesSpec.model_validate(options or {})
    return CyclesRenderer(_pyrender(gl, shading), settings)


def _cycles_options(spec, workers: int):
    """The spec's ``cycles:``, checked against this machine's Blender, with
    ``threads: 0`` made the machine's cores shared among ``workers``."""
    from .cycles_env import check_blender

    # Before any worker starts or anything is written: Blender's Python imports bpy 5.0.1 and finds
    # cycles.device (one short run, once per process); else one line with the fix.
    check_blender(spec.cycles.device, spec.source)
    if spec.cycles.threads:
        return spec.cycles
    return spec.cycles.model_copy(update={"threads": max(1, (os.cpu_count() or 1) // max(1, workers))})


@dataclass(frozen=True)
class Backend:
    """A renderer backend: ``make(gl, shading, options) -> Renderer``, called in
    the process that renders, after the OpenGL platform is set; and
    ``options(spec, workers)``, the backend's own settings from a spec (checked
    where the job starts; None: it has none), which ``make`` receives."""

    make: Callable
    options: Callable


#: Renderer backends by name (a spec's ``renders.renderer``).
BACKENDS = {"pyrender": Backend(_pyrender, _no_options), "cycles": Backend(_cycles, _cycles_options)}


def create_renderer(gl: str | None = None, llvmpipe_threads: int | None = None, backend: str = "pyrender",
                    shading: str = "pbr", options=None):
    """A renderer of ``backend`` (:data:`BACKENDS`) on ``gl`` ('osmesa' or 'egl';
    default: :func:`default_gl`), colour shaded with ``shading`` (``renders.shading``).

    ``llvmpipe_threads`` caps Mesa's software rasterizer threads (one per worker
    process avoids oversubscribing the cores); ignored on a GPU.
    """
    entry = BACKENDS.get(backend)
    if entry is None:
        raise PvnetDataError(f"renders.renderer: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    gl = gl or default_gl()
    _prepare_environment(gl, llvmpipe_threads)
    return entry.make(gl, shading, options)


@dataclass(frozen=True)
class RendererFactory:
    """Picklable factory: worker processes call it to make their own renderer."""

    gl: str | None = None
    llvmpipe_threads: int | None = None
    backend: str = "pyrender"
    shading: str = "pbr"
    #: The backend's own settings from the spec (``Backend.options``; for Cycles a frozen
    #: ``CyclesSpec``); None: its defaults.
    options: object = None

    @classmethod
    def for_spec(cls, spec, gl: str | None = None, llvmpipe_threads: int | None = None,
                 workers: int = 1) -> "RendererFactory":
        """The factory of a spec's renderer: its ``renders.renderer`` and
        ``renders.shading``, and the backend's own settings from the spec
        (:attr:`Backend.options`; ``workers``: how many share the machine)."""
        entry = BACKENDS.get(spec.renders.renderer)
        if entry is None:
            raise PvnetDataError(f"renders.renderer: expected one of {', '.join(BACKENDS)}, "
                                 f"got {spec.renders.renderer!r}")
        return cls(gl, llvmpipe_threads, spec.renders.renderer, spec.renders.shading, entry.options(spec, workers))

    def __call__(self):
        return create_renderer(self.gl, self.llvmpipe_threads, self.backend, self.shading, self.options)
