"""The renderers package itself (renderers/__init__.py): the OpenGL platform
chosen and set before OpenGL loads, and every backend bringing its own settings
from a spec, so that the factory names none; the factory pickles, as workers
receive it. Needs neither OpenGL nor Blender (Blender's check is replaced)."""

from __future__ import annotations

import ast
import inspect
import os
import pickle
import textwrap
from pathlib import Path

import pytest

import pvnet_data.renderers as renderers
from pvnet_data.errors import PvnetDataError
from pvnet_data.renderers import BACKENDS, GL_PLATFORMS, Backend, RendererFactory, default_gl
from pvnet_data.spec import RENDERERS, load_spec
from pvnet_data.spec.cycles import CyclesSpec


def test_the_platform_is_the_environment_s_or_egl_on_an_nvidia_machine(monkeypatch):
    for gl in GL_PLATFORMS:
        monkeypatch.setenv("PYOPENGL_PLATFORM", gl)
        assert default_gl() == gl
    monkeypatch.setenv("PYOPENGL_PLATFORM", "glx")  # not one of ours: the machine decides
    assert default_gl() == ("egl" if Path("/dev/nvidia0").exists() else "osmesa")


def test_an_unknown_platform_is_refused_before_anything_is_set(monkeypatch):
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    with pytest.raises(PvnetDataError, match=r"--gl: expected one of osmesa, egl, got 'wgl'"):
        renderers.create_renderer("wgl", 3)
    assert "LP_NUM_THREADS" not in os.environ


def test_every_backend_is_an_entry_with_its_own_settings(write_spec, monkeypatch):
    assert tuple(BACKENDS) == RENDERERS and all(isinstance(b, Backend) for b in BACKENDS.values())
    checked = []
    monkeypatch.setattr("pvnet_data.renderers.cycles_env.check_blender",
                        lambda device, source: checked.append((device, source)))
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    plain = load_spec(write_spec())
    assert BACKENDS["pyrender"].options(plain, 2) is None and checked == []

    spec = load_spec(write_spec("cycles.yaml", **{"renders.renderer": "cycles", "cycles.samples": 9}))
    options = BACKENDS["cycles"].options(spec, 3)
    assert isinstance(options, CyclesSpec) and checked == [("CPU", spec.source)]
    assert options.threads == 8 // 3 and options.model_copy(update={"threads": 0}) == spec.cycles  # the rest as is
    assert BACKENDS["cycles"].options(spec, 100).threads == 1
    fixed = load_spec(write_spec("fixed.yaml", **{"renders.renderer": "cycles", "cycles.threads": 5}))
    assert BACKENDS["cycles"].options(fixed, 3) is fixed.cycles

    factory = RendererFactory.for_spec(spec, "osmesa", 1, workers=3)
    assert (factory.backend, factory.options) == ("cycles", options)
    assert pickle.loads(pickle.dumps(factory)) == factory  # what a worker process receives


def test_the_factory_names_no_backend():
    """RendererFactory.for_spec asks the spec's entry of BACKENDS for its settings: no backend's name in it."""
    source = inspect.getsource(RendererFactory.for_spec)
    names = {n.value for n in ast.walk(ast.parse(textwrap.dedent(source)))
             if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    assert not any(b in text for b in BACKENDS for text in names), names
    assert "BACKENDS" in source
