"""One registry of renderer backends, named by the spec (``renders.renderer``):
the library names no backend, and a factory made for another spec is refused.
Needs no OpenGL (backends load theirs when a renderer is made)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from pvnet_data.errors import PvnetDataError, SpecError
from pvnet_data.generation.tiles import spec_renderer
from pvnet_data.renderers import BACKENDS, RendererFactory, create_renderer
from pvnet_data.spec import RENDERERS, load_spec

from conftest import REPO


def test_the_spec_names_exactly_the_registered_backends(write_spec):
    assert tuple(BACKENDS) == RENDERERS
    spec = load_spec(write_spec())
    assert spec.renders.renderer == "pyrender" and "renderer" not in spec.to_dict()["renders"]  # the old hashes
    with pytest.raises(SpecError, match=r"renders\.renderer: input should be 'pyrender'"):
        load_spec(write_spec("cycles.yaml", **{"renders.renderer": "cycles"}))
    with pytest.raises(PvnetDataError, match=r"renders\.renderer: expected one of pyrender, got 'cycles'"):
        create_renderer("osmesa", backend="cycles")


def test_the_factory_is_made_for_the_spec(write_spec):
    phong = load_spec(write_spec(**{"renders.shading": "phong"}))
    factory = RendererFactory.for_spec(phong, "osmesa", 1)
    assert (factory.backend, factory.shading, factory.gl) == ("pyrender", "phong", "osmesa")
    with pytest.raises(PvnetDataError, match=r"renders with pyrender and pbr shading, and the spec asks "
                                             r"renders\.renderer: pyrender, renders\.shading: phong"):
        spec_renderer(RendererFactory("osmesa", 1), phong)

    made = []
    spec_renderer(lambda: made.append(1), load_spec(write_spec()))  # a factory that names neither: pbr
    assert made == [1]


def _strings(tree) -> list[str]:
    """The string constants of a module that are not docstrings."""
    docs = {id(node.body[0].value) for node in ast.walk(tree)
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body
            and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant)}
    return [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)
            and id(n) not in docs]


def test_the_library_names_no_backend():
    offenders = []
    for path in sorted((REPO / "pvnet_data").rglob("*.py")):
        for text in _strings(ast.parse(path.read_text())):
            if "pvnet_data.renderers" in text or ("pyrender" in text and path.name != "spec.py"):
                offenders.append(f"{path.relative_to(REPO)}: {text[:60]!r}")
    # spec.py holds the names a spec may give (RENDERERS), which the registry matches.
    assert not offenders, offenders
