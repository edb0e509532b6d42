"""The library's shape: no import cycles between its modules, ``import
pvnet_data`` (everything but the PVNet trainer) never loads OpenGL or torch,
and no module grows past a readable size."""

from __future__ import annotations

import ast
import subprocess
import sys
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
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(mod, is_package, node)
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    targets.append(sub if sub in mods else base)
            for t in targets:
                while t and t not in mods:  # import pvnet_data.x.y where y is a name: the module x
                    t = t.rpartition(".")[0]
                if t in mods and t != mod:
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
    long = {m: n for m, p in module_files().items() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"
