"""``--set key.path=value`` overrides of spec data: applied to the YAML's data
before validation, and found again when a validation error is about a field
an override set, so that the error names the ``--set`` item, not the file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from pvnet_data.errors import SpecError

__all__ = ["apply_overrides", "override_of"]


def apply_overrides(data: dict, overrides: list[str], file: Path | None = None) -> dict:
    """Apply ``a.b=value`` overrides (value parsed as YAML) to nested spec data.

    An item that is malformed itself (no ``=``, no key, a value that is not
    YAML) is the command line's error, named as ``--set ITEM``; one that does
    not fit the data of ``file`` (an index past a list's end) names both."""
    for item in overrides:
        key, eq, raw = item.partition("=")
        if not eq or not key.strip():
            raise SpecError(None, f"--set {item}", "expected KEY=VALUE, e.g. --set renders.count=100 (VALUE as YAML)")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise SpecError(None, f"--set {item}", f"the value {raw!r} is not valid YAML ({exc.problem}); "
                                                   "quote a string with special characters") from None
        where = f" of {file}" if file is not None else ""
        parts = key.strip().split(".")
        node: Any = data
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise SpecError(None, f"--set {item}", f"expected a list index below {len(node)} at {part!r}"
                                                           f" (the list {'.'.join(parts[:i]) or 'at the top'}{where})")
                part = int(part)
            elif not isinstance(node, dict):
                raise SpecError(None, f"--set {item}", f"cannot set a field inside a {type(node).__name__} "
                                                       f"({'.'.join(parts[:i])}{where} is one)")
            if last:
                node[part] = value
            else:
                if isinstance(node, dict) and (part not in node or node[part] is None):
                    node[part] = {}
                node = node[part]
    return data


def override_of(field: str, overrides: list[str]) -> str | None:
    """The last ``--set`` item that sets ``field`` or a field around it."""
    dotted = field.replace("[", ".").replace("]", "")
    for item in reversed(overrides):
        key = item.partition("=")[0].strip()
        if key and (dotted == key or dotted.startswith(key + ".") or key.startswith(dotted + ".")):
            return item
    return None
