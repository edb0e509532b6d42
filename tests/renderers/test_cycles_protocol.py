"""The messages between pvnet-data and its Blender worker
(renderers/cycles_protocol.py): the documented layout, read back by hand;
arrays of every dtype the wire carries back as they were; a stream that ends
or is not a message is a ProtocolError. No Blender, no OpenGL."""

from __future__ import annotations

import io
import json
import struct

import numpy as np
import pytest

from pvnet_data.renderers.cycles_protocol import MAGIC, ProtocolError, read_message, write_message


def test_a_message_is_the_documented_bytes():
    """MAGIC, a 4-byte little-endian length, the JSON header naming the arrays,
    then each array as an 8-byte length and .npy bytes: parsed here by hand."""
    stream = io.BytesIO()
    box = np.array([1, 2, 3, 4], np.int64)
    write_message(stream, {"op": "render", "seed": 7}, {"box": box})
    data = stream.getvalue()
    assert data[:4] == MAGIC == b"PVDC"
    (n,) = struct.unpack("<I", data[4:8])
    header = json.loads(data[8:8 + n])
    assert header == {"op": "render", "seed": 7, "arrays": ["box"]}
    (size,) = struct.unpack("<Q", data[8 + n:16 + n])
    assert len(data) == 16 + n + size
    np.testing.assert_array_equal(np.load(io.BytesIO(data[16 + n:]), allow_pickle=False), box)


def test_messages_come_back_as_they_were_in_order():
    arrays = {"rgba": np.random.default_rng(0).random((3, 5, 4)).astype(np.float32),
              "index": np.arange(15, dtype=np.int32).reshape(3, 5),
              "texture": np.full((2, 2, 3), 200, np.uint8), "empty": np.zeros((0, 0), np.float32),
              "positions": np.asfortranarray(np.arange(12.0).reshape(4, 3))}  # not C-contiguous: written as such
    stream = io.BytesIO()
    write_message(stream, {"op": "scene", "nested": {"a": [1.5, None, "x"]}}, arrays)
    write_message(stream, {"op": "close"})
    stream.seek(0)
    header, back = read_message(stream)
    assert header == {"op": "scene", "nested": {"a": [1.5, None, "x"]}} and list(back) == list(arrays)
    for name, value in arrays.items():
        assert back[name].dtype == value.dtype and back[name].shape == value.shape
        np.testing.assert_array_equal(back[name], value)
    assert read_message(stream) == ({"op": "close"}, {})


@pytest.mark.parametrize("cut", [0, 3, 6, 12, -1])
def test_a_stream_that_ends_early_is_a_protocol_error(cut):
    stream = io.BytesIO()
    write_message(stream, {"op": "render"}, {"x": np.ones(4)})
    data = stream.getvalue()
    with pytest.raises(ProtocolError, match="stream closed"):
        read_message(io.BytesIO(data[:cut] if cut >= 0 else data[:-1]))


def test_what_is_not_a_message_is_a_protocol_error():
    with pytest.raises(ProtocolError, match="expected a message starting"):
        read_message(io.BytesIO(b"Fra:1 Mem:12M | Sample 1/4\n"))


def test_pickled_arrays_are_refused():
    """An object array would need a pickle, which numpy 1 cannot read from numpy 2: it is not written."""
    with pytest.raises(ValueError):
        write_message(io.BytesIO(), {"op": "x"}, {"bad": np.array([{"a": 1}], dtype=object)})
