"""One registry of renderer backends, named by the spec (``renders.renderer``):
the library imports no backend, and a factory made for another spec is refused;
the Renderer protocol is exactly what the library calls, and every backend
implements it. Needs no OpenGL (backends load theirs when a renderer is made);
what renderers/pyrender_adapter.py relies on in pyrender is
tests/renderers/test_pyrender_adapter.py's."""

from __future__ import annotations

import ast
import inspect

import pytest

from pvnet_data.errors import PvnetDataError, SpecError
from pvnet_data.generation.renderer import Renderer
from pvnet_data.generation.tiles import spec_renderer
from pvnet_data.renderers import BACKENDS, RendererFactory, create_renderer
from pvnet_data.spec import RENDERERS, load_spec

from conftest import REPO


def test_the_spec_names_exactly_the_registered_backends(write_spec):
    assert tuple(BACKENDS) == RENDERERS
    spec = load_spec(write_spec())
    assert spec.renders.renderer == "pyrender" and spec.to_dict()["renders"]["renderer"] == "pyrender"
    assert load_spec(write_spec("cycles.yaml", **{"renders.renderer": "cycles"})).renders.renderer == "cycles"
    with pytest.raises(SpecError, match=r"renders\.renderer: input should be 'pyrender' or 'cycles'"):
        load_spec(write_spec("mitsuba.yaml", **{"renders.renderer": "mitsuba"}))
    with pytest.raises(PvnetDataError, match=r"renders\.renderer: expected one of pyrender, cycles, got 'mitsuba'"):
        create_renderer("osmesa", backend="mitsuba")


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


#: What the library never imports: the backends' package, and what only a backend may load.
BACKEND_MODULES = ("pvnet_data.renderers", "pyrender", "bpy", "OpenGL")


def _names_backend(name: str) -> bool:
    return any(name == m or name.startswith(m + ".") for m in BACKEND_MODULES)


def backend_imports(tree, package: str) -> list[str]:
    """Where a module of package ``package`` (its dotted name), of source
    ``tree``, loads a backend: an ``import`` or ``from`` of :data:`BACKEND_MODULES` (or of one of
    their submodules, relative imports resolved), or an
    ``importlib.import_module`` or ``__import__`` call with a string among its
    arguments that names one (as a module or a part of one)."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [f"line {node.lineno}: import {a.name}" for a in node.names if _names_backend(a.name)]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1] + ([base] if base else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]
            if any(_names_backend(n) for n in names):
                found.append(f"line {node.lineno}: from {'.' * node.level}{node.module or ''} import "
                             f"{', '.join(a.name for a in node.names)}")
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
            if name not in ("import_module", "__import__"):
                continue
            texts = [c.value for a in [*node.args, *(k.value for k in node.keywords)] for c in ast.walk(a)
                     if isinstance(c, ast.Constant) and isinstance(c.value, str)]
            if any(_names_backend(t) or any(m.split(".")[-1] in t for m in BACKEND_MODULES) for t in texts):
                found.append(f"line {node.lineno}: {ast.unparse(node)}")
    return found


def test_the_library_names_no_backend():
    """No module of pvnet_data/ imports the renderers package or what only a
    backend loads (pyrender, bpy, OpenGL), not even inside a function nor by
    name (importlib), so that it cannot load one or special-case it; a
    backend's name in a string (the spec's RENDERERS, an error message) is
    fine, as it loads nothing."""
    offenders = []
    for path in sorted((REPO / "pvnet_data").rglob("*.py")):
        package = ".".join(path.relative_to(REPO).parent.parts)
        offenders += [f"{path.relative_to(REPO)}: {where}" for where in backend_imports(ast.parse(path.read_text()),
                                                                                       package)]
    assert not offenders, offenders


def test_the_backend_import_check_finds_each_way_to_load_one():
    """The check on small bad modules (and a good one), so that it can fail."""
    bad = {
        "import pyrender": "import pyrender",
        "import OpenGL.GL as gl": "import OpenGL.GL",
        "def f():\n    from pvnet_data.renderers import create_renderer": "from pvnet_data.renderers import",
        "from pvnet_data import renderers": "from pvnet_data import renderers",
        "from ..renderers.cycles_renderer import X": "from ..renderers.cycles_renderer import X",
        "from .. import renderers": "from .. import renderers",
        "import importlib\nimportlib.import_module('pvnet_data.renderers')": "importlib.import_module(",
        "from importlib import import_module as im\nimport_module(f'pvnet_data.{name}', 'renderers')":
            "import_module(",
        "m = __import__('bpy')": "__import__('bpy')",
    }
    for source, what in bad.items():
        found = backend_imports(ast.parse(source), "pvnet_data.generation")
        assert len(found) == 1 and what in found[0], (source, found)
    good = ("import numpy\nfrom pvnet_data.generation.renderer import Renderer\nfrom . import scene\n"
            "RENDERERS = ('pyrender', 'cycles')\nraise ValueError('renders.renderer: pyrender only')\n"
            "import importlib\nimportlib.import_module('pvnet_data.generation.scenes')\n")
    assert backend_imports(ast.parse(good), "pvnet_data.generation") == []


# --- the Renderer protocol ----------------------------------------------------------

def _protocol_methods() -> dict[str, list[str]]:
    """Method name -> parameter names, of pvnet_data.generation.renderer.Renderer."""
    return {name: list(inspect.signature(fn).parameters) for name, fn in vars(Renderer).items()
            if inspect.isfunction(fn) and not name.startswith("_")}


def _renderer_calls(tree) -> set[str]:
    """Attributes used on a name or attribute called ``renderer`` (``renderer.x()``,
    ``self.renderer.x``), and those looked up with getattr/hasattr (duck typing)."""
    def is_renderer(node):
        return (isinstance(node, ast.Name) and node.id == "renderer") or \
               (isinstance(node, ast.Attribute) and node.attr == "renderer")

    used = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and is_renderer(node.value):
            used.add(node.attr)
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("getattr", "hasattr")
              and len(node.args) >= 2 and is_renderer(node.args[0])):
            arg = node.args[1]
            used.add(arg.value if isinstance(arg, ast.Constant) else f"<{ast.unparse(arg)}>")
    return used


def test_the_protocol_lists_every_method_the_library_calls_on_a_renderer():
    called: dict[str, set[str]] = {}
    for path in sorted((REPO / "pvnet_data").rglob("*.py")):
        for name in _renderer_calls(ast.parse(path.read_text())):
            called.setdefault(name, set()).add(str(path.relative_to(REPO)))
    protocol = _protocol_methods()
    assert {"add_object", "render", "close"} <= set(called), f"the scan found too little: {called}"
    missing = {name: sorted(where) for name, where in called.items() if name not in protocol}
    assert not missing, f"the library uses these on a renderer, but the Renderer protocol lacks them: {missing}"
    unused = set(protocol) - set(called)
    assert not unused, f"Renderer protocol methods that no part of the library calls: {sorted(unused)}"

    tree = ast.parse("def f(ctx, self):\n    ctx.renderer.close(); self.renderer.add_object(1, m)\n"
                     "    renderer.render(); getattr(renderer, 'set_shading')\n    spec.renders.renderer\n")
    assert _renderer_calls(tree) == {"close", "add_object", "render", "set_shading"}


@pytest.mark.parametrize("file, name", [("pyrender_renderer.py", "PyrenderRenderer"),
                                        ("cycles_renderer.py", "CyclesRenderer")])
def test_every_backend_implements_the_protocol(file, name):
    """Read from the source, so that it needs no OpenGL nor Blender: every protocol
    method, with the protocol's parameter names in order."""
    path = REPO / "renderers" / file
    (cls,) = [n for n in ast.walk(ast.parse(path.read_text()))
              if isinstance(n, ast.ClassDef) and n.name == name]
    methods = {f.name: [a.arg for a in f.args.posonlyargs + f.args.args + f.args.kwonlyargs]
               for f in cls.body if isinstance(f, ast.FunctionDef)}
    for method, params in _protocol_methods().items():
        assert method in methods, f"{name} lacks the Renderer protocol's {method}()"
        assert methods[method] == params, f"{name}.{method}{tuple(methods[method])}: the protocol has {params}"
