"""The tests mirror the tree, and every module says its face (issue #30, part 9).

1. Every module with code of its own in ``pvnet_data/``, ``renderers/`` and
   ``cli.py`` has a test file named after it: ``pvnet_data/<sub>/<name>.py`` is
   tested in ``tests/<sub>/test_<name>.py``, ``pvnet_data/<name>.py`` in
   ``tests/test_<name>.py``, ``renderers/<name>.py`` in
   ``tests/renderers/test_<name>.py``, ``cli.py`` in ``tests/test_cli.py``. A
   package's ``__init__.py`` that only imports (re-exports) needs none; one with
   code of its own (a function, a class, a table) is tested in the file named
   after the package: ``pvnet_data/__init__.py`` in ``tests/test_pvnet_data.py``,
   ``renderers/__init__.py`` in ``tests/renderers/test_renderers.py``.
2. Every public module (its name does not start with ``_``) of ``pvnet_data/``
   and ``renderers/`` defines ``__all__``
   as a literal list of names, each of them defined in the module, as kornia does.

Both are read from the source (``ast``), never by importing: importing the
renderers would fix OpenGL's platform for the whole test process, and the
Blender worker imports ``bpy``. Each checker is tested on a small made-up tree.
"""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO

#: The source trees whose modules are mirrored, and the tests folder each maps to.
SOURCES = {"pvnet_data": "tests", "renderers": "tests/renderers"}
ROOT_MODULES = ("cli.py",)  #: modules at the repository root, mirrored into tests/


def _statements(tree: ast.Module) -> list[ast.stmt]:
    """A module's top-level statements, its docstring left out."""
    body = list(tree.body)
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]
    return body


def _is_all(node: ast.stmt) -> bool:
    targets = node.targets if isinstance(node, ast.Assign) else [getattr(node, "target", None)]
    return any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets)


def has_code_of_its_own(path: Path) -> bool:
    """True for a module, False for a package ``__init__.py`` that holds only its
    docstring, imports and ``__all__``."""
    if path.name != "__init__.py":
        return True
    return any(not isinstance(node, (ast.Import, ast.ImportFrom)) and not _is_all(node)
               for node in _statements(ast.parse(path.read_text(), str(path))))


def mirror_test(repo: Path, path: Path) -> Path:
    """The test file of the module at ``path`` (a file under ``repo``)."""
    rel = path.relative_to(repo)
    if len(rel.parts) == 1:
        return repo / "tests" / f"test_{rel.stem}.py"
    tests = repo / SOURCES[rel.parts[0]]
    inner = rel.parts[1:]
    if inner[-1] == "__init__.py":  # a package: the file named after it, beside its modules' files
        name = inner[-2] if len(inner) > 1 else rel.parts[0]
        return tests.joinpath(*inner[:-1], f"test_{name}.py")
    return tests.joinpath(*inner[:-1], f"test_{Path(inner[-1]).stem}.py")


def source_modules(repo: Path) -> list[Path]:
    """Every module of the mirrored trees and the root modules, sorted."""
    found = [repo / name for name in ROOT_MODULES if (repo / name).is_file()]
    for src in SOURCES:
        found += [p for p in (repo / src).rglob("*.py") if "__pycache__" not in p.parts]
    return sorted(found)


def missing_mirrors(repo: Path) -> list[str]:
    """``"<module> -> <its test file>"`` for each module with code of its own whose test file is missing."""
    return [f"{p.relative_to(repo)} -> {mirror_test(repo, p).relative_to(repo)}"
            for p in source_modules(repo) if has_code_of_its_own(p) and not mirror_test(repo, p).is_file()]


def _bound_names(nodes: list[ast.stmt]) -> set[str]:
    """The names a module's top-level statements bind (inside ``if`` and ``try`` too)."""
    names: set[str] = set()

    def targets(node) -> None:
        if isinstance(node, ast.Name):
            names.add(node.id)
        elif isinstance(node, (ast.Tuple, ast.List)):
            for elt in node.elts:
                targets(elt)
        elif isinstance(node, ast.Starred):
            targets(node.value)

    for node in nodes:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update((a.asname or a.name).split(".")[0] for a in node.names)
        elif isinstance(node, ast.Assign):
            for t in node.targets:
                targets(t)
        elif isinstance(node, (ast.AnnAssign, ast.AugAssign)):
            targets(node.target)
        elif isinstance(node, (ast.For, ast.AsyncFor, ast.With, ast.AsyncWith)):
            if isinstance(node, (ast.For, ast.AsyncFor)):
                targets(node.target)
            names |= _bound_names(node.body) | _bound_names(getattr(node, "orelse", []))
        elif isinstance(node, ast.If):
            names |= _bound_names(node.body) | _bound_names(node.orelse)
        elif isinstance(node, ast.Try):
            names |= _bound_names(node.body) | _bound_names(node.orelse) | _bound_names(node.finalbody)
            for handler in node.handlers:
                names |= _bound_names(handler.body)
    return names


def all_problems(repo: Path) -> list[str]:
    """``"<module>: <problem>"`` for each public module of ``pvnet_data/`` and
    ``renderers/`` without a sound ``__all__``: none, not a literal list of
    strings, naming what the module does not define, or a name twice."""
    problems = []
    for path in source_modules(repo):
        if path.name.startswith("_") or path.relative_to(repo).parts[0] not in SOURCES:
            continue
        rel = path.relative_to(repo)
        tree = ast.parse(path.read_text(), str(path))
        statements = [n for n in tree.body if isinstance(n, (ast.Assign, ast.AnnAssign)) and _is_all(n)]
        if not statements:
            problems.append(f"{rel}: no __all__")
            continue
        try:
            names = ast.literal_eval(statements[-1].value)
        except ValueError:
            names = None
        if not isinstance(names, (list, tuple)) or not all(isinstance(n, str) for n in names):
            problems.append(f"{rel}: __all__ is not a literal list of names")
            continue
        unknown = sorted(set(names) - _bound_names(tree.body))
        if unknown:
            problems.append(f"{rel}: __all__ names what it does not define: {', '.join(unknown)}")
        duplicated = sorted({n for n in names if names.count(n) > 1})
        if duplicated:
            problems.append(f"{rel}: __all__ names twice: {', '.join(duplicated)}")
    return problems


# --- the repository --------------------------------------------------------------


def test_every_module_has_its_mirror_test_file():
    missing = missing_mirrors(REPO)
    assert missing == [], f"{len(missing)} modules without their test file:\n" + "\n".join(missing)


def test_every_public_module_defines_a_sound_all():
    problems = all_problems(REPO)
    assert problems == [], f"{len(problems)} modules:\n" + "\n".join(problems)


# --- the checkers, on a made-up tree -----------------------------------------------


def _tree(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return root


def test_mirror_paths_follow_the_rule():
    repo = Path("/r")
    assert mirror_test(repo, repo / "pvnet_data/metrics.py") == repo / "tests/test_metrics.py"
    assert mirror_test(repo, repo / "pvnet_data/store/lock.py") == repo / "tests/store/test_lock.py"
    assert mirror_test(repo, repo / "pvnet_data/spec/train.py") == repo / "tests/spec/test_train.py"
    assert mirror_test(repo, repo / "renderers/colour.py") == repo / "tests/renderers/test_colour.py"
    assert mirror_test(repo, repo / "cli.py") == repo / "tests/test_cli.py"
    assert mirror_test(repo, repo / "pvnet_data/__init__.py") == repo / "tests/test_pvnet_data.py"
    assert mirror_test(repo, repo / "pvnet_data/store/__init__.py") == repo / "tests/store/test_store.py"
    assert mirror_test(repo, repo / "renderers/__init__.py") == repo / "tests/renderers/test_renderers.py"


def test_missing_mirrors_names_each_missing_test_file(tmp_path):
    repo = _tree(tmp_path, {
        "cli.py": "def main(): pass\n",
        "pvnet_data/__init__.py": '"""Doc."""\nfrom pvnet_data.a import f\n__all__ = ["f"]\n',  # re-exports only
        "pvnet_data/a.py": "def f(): pass\n",
        "pvnet_data/sub/__init__.py": "",
        "pvnet_data/sub/b.py": "X = 1\n",
        "pvnet_data/sub/c.py": "def g(): pass\n",
        "pvnet_data/other/__init__.py": "from os import path\ndef h(): pass\n",  # code of its own
        "renderers/__init__.py": "BACKENDS = {}\n",  # a table of its own
        "renderers/r.py": "def r(): pass\n",
        "tests/test_a.py": "", "tests/sub/test_c.py": "", "tests/renderers/test_r.py": "",
        "tests/sub/test_b_more.py": "",  # not b's mirror
    })
    assert missing_mirrors(repo) == [
        "cli.py -> tests/test_cli.py",
        "pvnet_data/other/__init__.py -> tests/other/test_other.py",
        "pvnet_data/sub/b.py -> tests/sub/test_b.py",
        "renderers/__init__.py -> tests/renderers/test_renderers.py",
    ]
    for rel in ("tests/test_cli.py", "tests/other/test_other.py", "tests/sub/test_b.py",
                "tests/renderers/test_renderers.py"):
        _tree(repo, {rel: ""})
    assert missing_mirrors(repo) == []


def test_all_problems_names_each_module_and_what_is_wrong(tmp_path):
    repo = _tree(tmp_path, {
        "cli.py": "def main(): pass\n",  # the composition root, not a library module: needs none
        "pvnet_data/__init__.py": "",  # not public: needs none
        "pvnet_data/_private.py": "def f(): pass\n",  # not public
        "pvnet_data/good.py": ("from os import path as p\nimport numpy.linalg\nA, (B, *C) = 1, (2, 3)\nD: int = 4\n"
                               "try:\n    import fast as E\nexcept ImportError:\n    E = None\n"
                               "if True:\n    class F: pass\nelse:\n    def F(): pass\n"
                               "__all__ = ['p', 'numpy', 'A', 'B', 'C', 'D', 'E', 'F']\n"),
        "pvnet_data/none.py": "def f(): pass\n",
        "pvnet_data/sub/unknown.py": "def f(): pass\ndef g():\n    h = 1\n__all__ = ['f', 'h', 'missing']\n",
        "pvnet_data/sub/computed.py": "NAMES = ['f']\n__all__ = NAMES + ['g']\n",
        "pvnet_data/sub/twice.py": "def f(): pass\n__all__ = ('f', 'f')\n",
        "renderers/r.py": "x = 1\n",
    })
    assert all_problems(repo) == [
        "pvnet_data/none.py: no __all__",
        "pvnet_data/sub/computed.py: __all__ is not a literal list of names",
        "pvnet_data/sub/twice.py: __all__ names twice: f",
        "pvnet_data/sub/unknown.py: __all__ names what it does not define: h, missing",
        "renderers/r.py: no __all__",
    ]
