"""The library's shape: each layer imports only what the table of
docs/architecture.md ("What may import what", read from the page) allows, no
import cycles between its modules, ``import pvnet_data`` (everything but the
PVNet trainer) never loads OpenGL or torch, and no module (nor a benchmark
script) grows past a readable size. That the library names no renderer
backend in a string is tests/renderers/test_renderer_registry.py's."""

from __future__ import annotations

import ast
import functools
import re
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
    """The library's modules, the renderers' and the benchmarks' scripts (cli.py,
    the composition root, is not held to it)."""
    files = {m: p for m, p in repository_modules().items() if layer_of(m) != "cli"}
    files.update({f"benchmarks/{p.name}": p for p in sorted((REPO / "benchmarks").glob("*.py"))})
    long = {m: n for m, p in files.items() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


# --- the layer table ------------------------------------------------------------------
# docs/architecture.md's "What may import what", read from the page itself: the
# table there is the only copy. The standard library (sys.stdlib_module_names)
# is allowed everywhere, and each layer may import its own modules.

ARCHITECTURE = REPO / "docs" / "architecture.md"
TABLE_HEADING = "## What may import what"
COLUMNS = ("layer", "its modules", "may import of the library", "third-party, anywhere",
           "third-party, only inside functions")


class TableError(Exception):
    """docs/architecture.md's layer table cannot be read, or names what is not there."""


@dataclass(frozen=True)
class Row:
    """What the modules of one layer may import."""

    layer: str
    covers: tuple[str, ...] = ()  #: the layer's modules: dotted names, each with what lies below it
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


def _without_brackets(cell: str, where: str) -> str:
    """``cell`` less what is in round brackets (the reader's notes), nested or not."""
    out, depth = [], 0
    for ch in cell:
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth -= 1
            if depth < 0:
                raise TableError(f"{where}: a ')' without its '(' in {cell!r}")
        elif depth == 0:
            out.append(ch)
    if depth:
        raise TableError(f"{where}: a '(' without its ')' in {cell!r}")
    return "".join(out)


def _names(cell: str, where: str) -> tuple[str, ...] | str:
    """A cell's names: ``none`` -> (), ``all`` -> "all", else the names in
    backticks separated by commas; anything else outside brackets is refused."""
    bare = _without_brackets(cell, where).strip()
    if bare in ("none", "all"):
        return () if bare == "none" else "all"
    items = [item.strip() for item in bare.split(",")]
    names = []
    for item in items:
        m = re.fullmatch(r"`([A-Za-z_][A-Za-z0-9_.]*)`", item)
        if m is None:
            raise TableError(f"{where}: expected `none`, `all` or names in backticks separated by commas, "
                             f"found {item!r} in {cell!r}")
        names.append(m.group(1))
    return tuple(names)


def _absolute(name: str) -> str:
    """A library name of the table as a module name: ``store.files`` -> ``pvnet_data.store.files``."""
    return name if name.split(".")[0] in (PACKAGE, "pvnet_data_app") else f"{PACKAGE}.{name}"


def parse_layer_table(text: str, known: set[str], source: str = "docs/architecture.md") -> dict[str, Row]:
    """The rows of the table under :data:`TABLE_HEADING` in ``text``, by layer.

    ``known`` are the repository's module names: a library name that is
    neither a layer of the table nor one of them is refused, as is a row
    that cannot be read. Raises :class:`TableError` saying where and why."""
    lines = text.splitlines()
    try:
        at = next(i for i, line in enumerate(lines) if line.strip() == TABLE_HEADING)
    except StopIteration:
        raise TableError(f"{source}: no heading {TABLE_HEADING!r}") from None
    rows_text, i = [], at + 1
    while i < len(lines) and not lines[i].startswith("|"):
        if lines[i].startswith("#"):
            break
        i += 1
    while i < len(lines) and lines[i].startswith("|"):
        rows_text.append((i + 1, lines[i]))
        i += 1
    if len(rows_text) < 3:
        raise TableError(f"{source}: no table (a header, its rule and rows) under {TABLE_HEADING!r}")

    def cells(line: str) -> list[str]:
        return [c.strip() for c in line.strip().strip("|").split("|")]

    (head_no, head), (_, rule) = rows_text[0], rows_text[1]
    if tuple(c.lower() for c in cells(head)) != COLUMNS:
        raise TableError(f"{source}:{head_no}: the table's columns must be {' | '.join(COLUMNS)}, "
                         f"found {' | '.join(cells(head))}")
    if not all(re.fullmatch(r":?-{3,}:?", c) for c in cells(rule)):
        raise TableError(f"{source}:{head_no + 1}: the header's rule must be |---|...|, found {rule!r}")
    raw = {}
    for no, line in rows_text[2:]:
        where = f"{source}:{no}"
        row = cells(line)
        if len(row) != len(COLUMNS):
            raise TableError(f"{where}: a row of {len(COLUMNS)} cells ({' | '.join(COLUMNS)}) expected, "
                             f"found {len(row)}")
        layer = _names(row[0], where + ", layer")
        if isinstance(layer, str) or len(layer) != 1:
            raise TableError(f"{where}: the layer column must hold one name in backticks, found {row[0]!r}")
        if layer[0] in raw:
            raise TableError(f"{where}: layer {layer[0]!r} has a second row")
        named = [_names(c, f"{where}, {col}") for c, col in zip(row[1:], COLUMNS[1:])]
        if isinstance(named[0], str) or not named[0]:
            raise TableError(f"{where}: layer {layer[0]!r} must name its modules (not {row[1]!r})")
        if named[3] == "all":
            raise TableError(f"{where}: 'all' is not a list of names allowed only inside functions")
        raw[layer[0]] = named

    everything = tuple(raw)
    third = tuple(sorted({n for named in raw.values() for cell in named[2:] if not isinstance(cell, str)
                          for n in cell}))
    covered: dict[str, str] = {}
    table = {}
    for layer, (covers, library, anywhere, inside) in raw.items():
        covers = tuple(_absolute(n) for n in covers)
        for c in covers:
            if c in covered:
                raise TableError(f"{source}: {c} is among the modules of both {covered[c]!r} and {layer!r}")
            covered[c] = layer
        layers, modules = [layer], []
        for name in (everything if library == "all" else library):
            if name in raw:
                if name not in layers:
                    layers.append(name)
            elif _absolute(name) in known:
                modules.append(_absolute(name))
            else:
                raise TableError(f"{source}: the row of {layer!r} names {name!r}, which is neither a layer of "
                                 f"the table ({', '.join(everything)}) nor a module ({_absolute(name)} is none)")
        table[layer] = Row(layer, covers, tuple(layers), tuple(modules),
                           third if anywhere == "all" else anywhere, inside)
    return table


def repository_modules() -> dict[str, Path]:
    """The library's modules, renderers/ as pvnet_data.renderers and cli.py as
    pvnet_data_app.cli (pyproject.toml's mapping)."""
    mods = module_files(ROOT)
    for name, path in module_files(REPO / "renderers").items():
        mods["pvnet_data.renderers" + name[len("renderers"):]] = path
    mods["pvnet_data_app.cli"] = REPO / "cli.py"
    return mods


@functools.cache
def layer_table() -> dict[str, Row]:
    """docs/architecture.md's layer table, read once."""
    return parse_layer_table(ARCHITECTURE.read_text(), set(repository_modules()))


def layer_of(module: str, table: dict[str, Row] | None = None) -> str | None:
    """The table's row of a module, by the modules its rows name (the longest
    that holds it): ``pvnet_data.store.shards`` -> store; the repository's
    renderers/ and cli.py by their installed names. The package itself is
    only its ``__init__``, not what lies below it."""
    best, length = None, -1
    for row in (table or layer_table()).values():
        for c in row.covers:
            if (module == c or (c != PACKAGE and module.startswith(c + "."))) and len(c) > length:
                best, length = row.layer, len(c)
    return best


def layer_violations(mods: dict[str, Path], table: dict[str, Row] | None = None) -> list[str]:
    """Each import of ``mods`` that the table refuses: the file and line, the
    module, the import and the row."""
    table = table or layer_table()
    problems = []
    for mod, path in sorted(mods.items()):
        shown = path.relative_to(REPO) if path.is_relative_to(REPO) else path
        row = table.get(layer_of(mod, table))
        if row is None:
            problems.append(f"{shown}: {mod} is in no row of the table")
            continue
        for imp in imports_of(mod, path, mods):
            top = imp.target.split(".")[0]
            if top in sys.stdlib_module_names:
                continue
            if top in (PACKAGE, "pvnet_data_app"):
                target = _known(imp.target, mods) or imp.target
                ok = target == mod or target in row.modules or layer_of(target, table) in row.layers
            else:
                ok = top in row.third_party or (imp.in_function and top in row.in_functions)
            if not ok:
                where = "inside a function" if imp.in_function else "at module level"
                problem = (f"{shown}:{imp.line}: {mod} imports {imp.target} {where}; "
                           f"the table's row {row.layer!r} allows {row.allows()}")
                if problem not in problems:  # from m import a, b: one line, not one per name
                    problems.append(problem)
    return problems


def test_the_layer_table_reads():
    """The page's table reads, and each module it names for a layer holds a module."""
    try:
        table = layer_table()
    except TableError as exc:
        raise AssertionError(f"docs/architecture.md's layer table: {exc}") from None
    mods = repository_modules()
    stale = sorted(f"{row.layer}: {c}" for row in table.values() for c in row.covers
                   if not any(m == c or m.startswith(c + ".") for m in mods))
    assert not stale, f"modules the table names for a layer that do not exist: {stale}"


def test_every_layer_imports_only_what_the_table_allows():
    mods = repository_modules()
    stale = set(layer_table()) - {layer_of(m) for m in mods}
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


_GOOD = """# A page

## What may import what

| layer | its modules | may import of the library | third-party, anywhere | third-party, only inside functions |
|---|---|---|---|---|
| `base` | `errors`, `spec` (the subpackage) | `base` (each other) | `numpy`, `yaml` | none |
| `store` | `store` | `base`, `pvnet_data` (its `__version__`) | `h5py` | `cv2` (on use) |
| `cli` | `pvnet_data_app.cli` | all | all | none |

## Next
"""
_KNOWN = {"pvnet_data", "pvnet_data.errors", "pvnet_data.spec", "pvnet_data.store", "pvnet_data.store.files",
          "pvnet_data_app.cli"}


def test_the_layer_table_is_read_from_the_page():
    table = parse_layer_table(_GOOD, _KNOWN)
    assert table == {
        "base": Row("base", ("pvnet_data.errors", "pvnet_data.spec"), ("base",), (), ("numpy", "yaml"), ()),
        "store": Row("store", ("pvnet_data.store",), ("store", "base"), ("pvnet_data",), ("h5py",), ("cv2",)),
        "cli": Row("cli", ("pvnet_data_app.cli",), ("cli", "base", "store"), (), ("cv2", "h5py", "numpy", "yaml"),
                   ())}
    assert [layer_of(m, table) for m in ("pvnet_data.spec.hashing", "pvnet_data.store.files", "pvnet_data",
                                         "pvnet_data_app.cli", "pvnet_data.formats.bop")] == \
        ["base", "store", None, "cli", None]


def test_a_layer_table_it_cannot_read_fails_saying_why():
    def refused(old: str, new: str) -> str:
        text = _GOOD.replace(old, new)
        assert text != _GOOD
        try:
            parse_layer_table(text, _KNOWN, "page.md")
        except TableError as exc:
            return str(exc)
        raise AssertionError(f"read a table with {new!r}")

    assert "page.md: no heading '## What may import what'" in refused("## What may import what", "## Imports")
    assert "page.md:8: a row of 5 cells (layer | its modules" in refused("| `h5py` | `cv2` (on use) |", "| `h5py` |")
    assert "the row of 'store' names 'generation', which is neither a layer of the table (base, store, cli) " \
           "nor a module (pvnet_data.generation is none)" in refused("`base`, `pvnet_data`", "`generation`")
    assert "page.md:7, may import of the library: expected `none`, `all` or names in backticks" in \
        refused("`base` (each other)", "each other")
    assert "a '(' without its ')'" in refused("(the subpackage)", "(the subpackage")
    assert "the table's columns must be" in refused("| layer | its modules |", "| layer | modules |")
    assert "layer 'store' has a second row" in refused("| `cli` |", "| `store` |")
    assert "pvnet_data.store is among the modules of both 'store' and 'cli'" in \
        refused("| `pvnet_data_app.cli` |", "| `store` |")
