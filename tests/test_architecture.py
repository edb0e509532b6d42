"""The library's shape: each layer imports only what the table of
docs/architecture.md ("What may import what") allows, no import cycles between
its modules, ``import pvnet_data`` (everything but the PVNet trainer) never
loads OpenGL or torch, and no module grows past a readable size. That the
library names no renderer backend in a string is tests/renderers/test_renderer_registry.py's."""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from conftest import REPO

PACKAGE = "pvnet_data"
ROOT = REPO / PACKAGE
MAX_LINES = 450


def module_files(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package at ``root``."""
    mods = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute name ``from <node.module> import ...`` refers to inside ``module``."""
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


@dataclass(frozen=True)
class Import:
    target: str  #: the absolute name imported (``from a import b``: ``a.b`` where that is a module, else ``a``)
    line: int
    in_function: bool  #: inside a function (run on use), not at module level


def imports_of(module: str, path: Path, mods) -> list[Import]:
    """Every import of ``module`` (its file ``path``), at module level or inside
    functions; ``mods`` are the known module names."""
    is_package = path.name == "__init__.py"
    found = []

    def visit(node, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            targets = []
            if isinstance(child, ast.Import):
                targets = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = _resolve(module, is_package, child)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in child.names]
            found.extend(Import(t, child.lineno, in_function) for t in targets)
            visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

    visit(ast.parse(path.read_text(), str(path)), False)
    return found


def _known(name: str, mods) -> str:
    """The module ``name`` lies in: ``import pvnet_data.x.y`` where y is a name imports x."""
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """module -> the package's modules it imports, at module level or inside functions.

    ``from a import b`` counts as importing ``a.b`` where that is a module, else
    ``a``. Importing ``a.b.c`` also runs ``a/__init__`` and ``a/b/__init__``;
    those package edges are left out (a package that re-exports its modules
    would otherwise be a cycle with each of them), except where the import
    names the package itself.
    """
    mods = module_files(root)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        for imp in imports_of(mod, path, mods):
            t = _known(imp.target, mods)
            if t and t != mod:
                graph[mod].add(t)
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (as a path a -> ... -> a) per strongly connected component with more than one module."""
    index, low, on_stack, stack, comps = {}, {}, set(), [], []
    counter = [0]

    def strongconnect(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            comps.append(comp)

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10 * len(graph) + 100))
    for v in sorted(graph):
        if v not in index:
            strongconnect(v)

    cycles = []
    for comp in comps:
        if len(comp) < 2:
            continue
        start = min(comp)
        # Shortest way back to start inside the component (breadth first).
        prev, frontier, found = {start: None}, [start], None
        while frontier and found is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v] & comp):
                    if w == start:
                        found = v
                        break
                    if w not in prev:
                        prev[w] = v
                        nxt.append(w)
                if found is not None:
                    break
            frontier = nxt
        path, v = [], found
        while v is not None:
            path.append(v)
            v = prev[v]
        cycles.append(path[::-1] + [start])
    return sorted(cycles)


def test_the_graph_sees_relative_and_function_level_imports(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from .sub.a import f\n")
    (pkg / "errors.py").write_text("import os\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "a.py").write_text("from ..errors import E\nfrom . import b\n\ndef f():\n    import pkg.c.x\n")
    (pkg / "sub" / "b.py").write_text("from pkg import errors\n")
    (pkg / "c.py").write_text("def g():\n    from pkg.sub.a import f\n")
    graph = import_graph(pkg)
    assert graph == {"pkg": {"pkg.sub.a"}, "pkg.errors": set(), "pkg.sub": set(),
                     "pkg.sub.a": {"pkg.errors", "pkg.sub.b", "pkg.c"}, "pkg.sub.b": {"pkg.errors"},
                     "pkg.c": {"pkg.sub.a"}}
    assert find_cycles(graph) == [["pkg.c", "pkg.sub.a", "pkg.c"]]
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b"}, "b": set()}) == []
    node = ast.parse("from ..store import dataset").body[0]
    assert _resolve("pvnet_data.formats.bop", False, node) == "pvnet_data.store"
    node = ast.parse("from . import jobs").body[0]
    assert _resolve("pvnet_data.generation", True, node) == "pvnet_data.generation"


def test_no_import_cycles():
    cycles = find_cycles(import_graph())
    assert not cycles, "import cycles in the library:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_library_imports_without_opengl_or_torch():
    """Every module but the PVNet trainer's (pvnet_data.pvnet) imports in a fresh
    process without loading OpenGL, pyrender, torch or the renderers package.

    The repository's renderers/ and cli.py, installed as pvnet_data.renderers and
    pvnet_data_app.cli (see pyproject.toml), lie outside ROOT and so are not
    imported here; they must stay unloaded."""
    code = ("import sys, importlib, pvnet_data\n"
            f"names = {sorted(m for m in module_files() if not m.startswith(PACKAGE + '.pvnet'))!r}\n"
            "for n in names: importlib.import_module(n)\n"
            "bad = [m for m in ('OpenGL', 'pyrender', 'torch', 'renderers', 'pvnet_data.renderers', 'cli',\n"
            "                   'pvnet_data_app') if m in sys.modules]\n"
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def test_no_module_is_too_long():
    """The library's modules and the renderers' (cli.py, the composition root, is not held to it)."""
    mods = {m: p for m, p in repository_modules().items() if layer_of(m) != "cli"}
    long = {m: n for m, p in mods.items() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


# --- the layer table ------------------------------------------------------------------
# docs/architecture.md's "What may import what", as data: change the two together.
# The standard library (sys.stdlib_module_names) is allowed everywhere.

BASE = ("errors", "spec", "progress", "geometry", "placed", "keypoints", "metrics")


@dataclass(frozen=True)
class Row:
    """What the modules of one layer may import."""

    layer: str
    layers: tuple[str, ...] = ()  #: the library's layers, every module of them
    modules: tuple[str, ...] = ()  #: single modules of other layers, by exact name
    third_party: tuple[str, ...] = ()  #: top-level names, anywhere
    in_functions: tuple[str, ...] = ()  #: top-level names, only inside functions (loaded on use)

    def allows(self) -> str:
        parts = [f"layers {', '.join(self.layers) or 'none'}"]
        if self.modules:
            parts.append(f"modules {', '.join(self.modules)}")
        parts.append(f"third-party {', '.join(self.third_party) or 'none'}")
        if self.in_functions:
            parts.append(f"inside functions {', '.join(self.in_functions)}")
        return "; ".join(parts)


_ROWS = (
    Row("base", ("base",), (), ("numpy", "scipy", "pydantic", "yaml", "tqdm")),
    Row("store", ("base", "store"), (), ("numpy", "h5py", "cv2")),
    Row("assets", ("base", "assets"), ("pvnet_data.store.files", "pvnet_data.store.images"),
        ("numpy", "scipy", "trimesh", "cv2")),
    Row("generation", ("base", "store", "assets", "generation"), ("pvnet_data",),
        ("numpy", "scipy", "trimesh", "cv2", "h5py"), ("ray", "pybullet", "networkx")),
    Row("formats", ("base", "store", "assets", "generation", "formats"), (), ("numpy", "cv2"), ("pycocotools",)),
    Row("reports", ("base", "reports"),
        ("pvnet_data.store.dataset", "pvnet_data.store.outputs", "pvnet_data.store.files"),
        ("numpy", "cv2"), ("matplotlib", "PIL")),
    Row("pvnet", ("base", "store", "assets", "generation", "formats", "reports", "pvnet"), ("pvnet_data",),
        ("numpy", "scipy", "cv2", "pydantic", "torch"), ("matplotlib",)),
    Row("api"),  # pvnet_data/__init__.py: names the public API's modules, imported by name on first use
    Row("renderers", ("renderers",), ("pvnet_data.generation.renderer", "pvnet_data.generation.scene", "pvnet_data.geometry", "pvnet_data.errors",
                                      "pvnet_data.spec", "pvnet_data.spec.renders", "pvnet_data.spec.cycles",
                                      "pvnet_data.store.files"),
        # The Blender worker runs as a script in Blender's environment: its siblings by their own names.
        ("numpy", "pyrender", "OpenGL", "cycles_protocol", "cycles_bpy"), ("bpy", "mathutils", "OpenImageIO")),
)
LAYER_TABLE = {row.layer: row for row in _ROWS}
# cli.py, the composition root: all of it (every layer, whatever any row allows).
LAYER_TABLE["cli"] = Row("cli", tuple(LAYER_TABLE), (),
                         tuple(sorted({m for r in _ROWS for m in r.third_party + r.in_functions})))


def layer_of(module: str) -> str | None:
    """The table's row of a module: ``pvnet_data.store.shards`` -> store; the
    repository's renderers/ and cli.py by their installed names."""
    parts = module.split(".")
    if parts[0] == "pvnet_data_app":
        return "cli"
    if parts[0] != PACKAGE:
        return None
    if len(parts) == 1:
        return "api"
    return "base" if parts[1] in BASE else parts[1] if parts[1] in LAYER_TABLE else None


def repository_modules() -> dict[str, Path]:
    """The library's modules, renderers/ as pvnet_data.renderers and cli.py as
    pvnet_data_app.cli (pyproject.toml's mapping)."""
    mods = module_files(ROOT)
    for name, path in module_files(REPO / "renderers").items():
        mods["pvnet_data.renderers" + name[len("renderers"):]] = path
    mods["pvnet_data_app.cli"] = REPO / "cli.py"
    return mods


def layer_violations(mods: dict[str, Path]) -> list[str]:
    """Each import of ``mods`` that the table refuses: the file and line, the
    module, the import and the row."""
    problems = []
    for mod, path in sorted(mods.items()):
        shown = path.relative_to(REPO) if path.is_relative_to(REPO) else path
        row = LAYER_TABLE.get(layer_of(mod))
        if row is None:
            problems.append(f"{shown}: {mod} is in no row of the table")
            continue
        for imp in imports_of(mod, path, mods):
            top = imp.target.split(".")[0]
            if top in sys.stdlib_module_names:
                continue
            if top in (PACKAGE, "pvnet_data_app"):
                target = _known(imp.target, mods) or imp.target
                ok = target == mod or target in row.modules or layer_of(target) in row.layers
            else:
                ok = top in row.third_party or (imp.in_function and top in row.in_functions)
            if not ok:
                where = "inside a function" if imp.in_function else "at module level"
                problems.append(f"{shown}:{imp.line}: {mod} imports {imp.target} {where}; "
                                f"the table's row {row.layer!r} allows {row.allows()}")
    return problems


def test_every_layer_imports_only_what_the_table_allows():
    mods = repository_modules()
    stale = set(LAYER_TABLE) - {layer_of(m) for m in mods}
    assert not stale, f"rows of the table that cover no module: {sorted(stale)}"
    problems = layer_violations(mods)
    assert not problems, "imports that docs/architecture.md's layer table refuses:\n" + "\n".join(problems)


def test_the_layer_check_names_module_import_and_row(tmp_path):
    files = {"pvnet_data.geometry": "import numpy\nimport os\nimport torch\n",
             "pvnet_data.store.shards": "from pvnet_data import geometry\nfrom ..generation.renderer import R\n",
             "pvnet_data.reports.stats": "import matplotlib\n\ndef plot():\n    import matplotlib\n",
             "pvnet_data.generation.renderer": "def f():\n    from pvnet_data.renderers import create_renderer\n",
             "pvnet_data.renderers": "from .pyrender_renderer import P\nimport scipy\n",
             "pvnet_data.renderers.pyrender_renderer": "import pyrender\nfrom pvnet_data.store import shards\n"}
    mods = {}
    for name, text in files.items():
        path = tmp_path / f"{name}.py"
        path.write_text(text)
        mods[name] = path if name != "pvnet_data.renderers" else path.rename(tmp_path / "__init__.py")
    problems = [p.split(": ", 1)[1].split(";")[0] for p in layer_violations(mods)]
    assert problems == [
        "pvnet_data.generation.renderer imports pvnet_data.renderers inside a function",
        "pvnet_data.geometry imports torch at module level",
        "pvnet_data.renderers imports scipy at module level",
        "pvnet_data.renderers.pyrender_renderer imports pvnet_data.store.shards at module level",
        "pvnet_data.reports.stats imports matplotlib at module level",
        "pvnet_data.store.shards imports pvnet_data.generation.renderer at module level"]
    assert "the table's row 'base' allows layers base; third-party numpy, scipy" in layer_violations(mods)[1]
