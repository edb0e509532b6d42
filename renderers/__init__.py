"""Offscreen renderers for pvnet-data, kept out of the library so that
``import pvnet_data`` never loads OpenGL.

``create_renderer(gl)`` returns a :class:`pvnet_data.generation.renderer.Renderer`;
``RendererFactory(gl)`` is the picklable form that worker processes call.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from pvnet_data.errors import MissingDependencyError, PvnetDataError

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


def create_renderer(gl: str | None = None, llvmpipe_threads: int | None = None):
    """A pyrender offscreen renderer on ``gl`` ('osmesa' or 'egl'; default: :func:`default_gl`).

    ``llvmpipe_threads`` caps Mesa's software rasterizer threads (one per worker
    process avoids oversubscribing the cores); ignored on a GPU.
    """
    gl = gl or default_gl()
    _prepare_environment(gl, llvmpipe_threads)
    try:
        from .pyrender_renderer import PyrenderRenderer
    except ImportError as exc:
        raise MissingDependencyError(
            f"rendering needs pyrender and PyOpenGL>=3.1.5 ({exc}); install them with "
            "`pip install -e '.[render]' && pip install --no-deps pyrender==0.1.45` (see README)") from None
    return PyrenderRenderer(gl)


@dataclass(frozen=True)
class RendererFactory:
    """Picklable factory: worker processes call it to make their own renderer."""

    gl: str | None = None
    llvmpipe_threads: int | None = None

    def __call__(self):
        return create_renderer(self.gl, self.llvmpipe_threads)
