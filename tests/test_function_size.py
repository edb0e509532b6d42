"""No function or method of the library, the renderers or the command is over
80 lines (issue #30, part 7): a long function is several steps that want names
of their own. Nested functions count on their own and inside the one that holds
them; a decorator's lines do not count."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO

LIMIT = 80
#: What is held to the limit: the package, the renderer backends and the command.
CHECKED = ("pvnet_data", "renderers", "cli.py")


def long_functions(source: str, filename: str, limit: int = LIMIT) -> list[str]:
    """``file:line name is N lines`` for each function or method in ``source``
    (nested ones too) longer than ``limit`` lines, from its ``def`` to its last line."""
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            length = node.end_lineno - node.lineno + 1
            if length > limit:
                found.append((node.lineno, f"{filename}:{node.lineno} {node.name} is {length} lines"))
    return [line for _, line in sorted(found)]


def checked_files() -> list[Path]:
    files = []
    for name in CHECKED:
        path = REPO / name
        files += [path] if path.is_file() else sorted(path.rglob("*.py"))
    return files


def test_no_function_is_over_80_lines():
    files = checked_files()
    assert len(files) > 50 and REPO / "cli.py" in files  # the tree was found, not an empty folder
    offenders = [line for path in files
                 for line in long_functions(path.read_text(encoding="utf-8"), str(path.relative_to(REPO)))]
    assert not offenders, f"over {LIMIT} lines (split into named steps):\n" + "\n".join(offenders)


def _function(name: str, body_lines: int, indent: str = "") -> str:
    body = "".join(f"{indent}    x{i} = {i}\n" for i in range(body_lines))
    return f"{indent}def {name}():\n{body}"


def test_the_checker_names_a_long_function_and_where_it_is():
    at_limit = _function("short", LIMIT - 1)  # the def line and 79 more: 80 lines, allowed
    too_long = _function("long", LIMIT)  # 81 lines
    source = at_limit + "\n\n" + too_long
    assert long_functions(source, "made_up.py") == [f"made_up.py:{LIMIT + 3} long is {LIMIT + 1} lines"]
    assert long_functions(at_limit, "made_up.py") == []


def test_the_checker_finds_long_methods_and_nested_and_async_functions():
    method = "class C:\n" + _function("method", LIMIT, indent="    ")
    nested = "def outer():\n" + _function("inner", LIMIT, indent="    ")
    coroutine = "async " + _function("coro", LIMIT)
    assert long_functions(method, "m.py") == [f"m.py:2 method is {LIMIT + 1} lines"]
    # The outer function holds the inner one's lines too: both are named.
    assert long_functions(nested, "n.py") == [f"n.py:1 outer is {LIMIT + 2} lines",
                                              f"n.py:2 inner is {LIMIT + 1} lines"]
    assert long_functions(coroutine, "c.py") == [f"c.py:1 coro is {LIMIT + 1} lines"]
