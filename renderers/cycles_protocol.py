"""The messages between pvnet-data and its Blender worker process.

Blender (``bpy`` 5.0.1) needs numpy < 2 and pvnet-data numpy >= 2, so Blender
runs in a process and an environment of its own (:mod:`renderers.cycles_worker`)
and the two talk over the worker's stdin and a pipe of its own. This module is
the one both sides import: it needs only the standard library and numpy, and
reads and writes the same bytes under either numpy major.

A message is ``MAGIC``, a 4-byte little-endian length, that many bytes of
UTF-8 JSON (the header: a dict whose ``"arrays"`` names the arrays that follow,
in order), then for each array an 8-byte length and the array as ``.npy``
bytes (``np.save``; read with ``allow_pickle=False``). Pickles are not used:
numpy 2 pickles arrays under ``numpy._core``, which numpy 1 cannot load.
"""

from __future__ import annotations

import io
import json
import struct

import numpy as np

__all__ = ["MAGIC", "ProtocolError", "read_message", "write_message"]

MAGIC = b"PVDC"


class ProtocolError(RuntimeError):
    """The other side closed the stream or wrote something that is not a message."""


def _read_exact(stream, n: int) -> bytes:
    chunks, left = [], n
    while left:
        chunk = stream.read(left)
        if not chunk:
            raise ProtocolError(f"stream closed after {n - left} of {n} bytes")
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def write_message(stream, header: dict, arrays: dict | None = None) -> None:
    """Write one message (``header`` as JSON, then ``arrays`` by name) and flush."""
    arrays = arrays or {}
    head = json.dumps({**header, "arrays": list(arrays)}).encode()
    parts = [MAGIC, struct.pack("<I", len(head)), head]
    for value in arrays.values():
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(value), allow_pickle=False)
        data = buf.getvalue()
        parts += [struct.pack("<Q", len(data)), data]
    stream.write(b"".join(parts))
    stream.flush()


def read_message(stream) -> tuple[dict, dict]:
    """Read one message: its header and its arrays by name."""
    magic = _read_exact(stream, 4)
    if magic != MAGIC:
        raise ProtocolError(f"expected a message starting {MAGIC!r}, got {magic!r}")
    (n,) = struct.unpack("<I", _read_exact(stream, 4))
    header = json.loads(_read_exact(stream, n).decode())
    arrays = {}
    for name in header.pop("arrays", []):
        (size,) = struct.unpack("<Q", _read_exact(stream, 8))
        arrays[name] = np.load(io.BytesIO(_read_exact(stream, size)), allow_pickle=False)
    return header, arrays
