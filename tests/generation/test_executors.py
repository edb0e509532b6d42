"""A worker's set-up: one renderer for every part it makes, closed once."""

from __future__ import annotations

from pvnet_data.generation import executors


class _Renderer:
    def __init__(self, log):
        self.log = log

    def close(self):
        self.log.append("closed")


class _Factory:
    backend, shading = "pyrender", "pbr"

    def __init__(self):
        self.log = []

    def __call__(self):
        self.log.append("made")
        return _Renderer(self.log)


def _context_of(name):
    def make(payload, factory):
        return {"part": name, "renderer": factory(), "backend": factory.backend}
    return make


def test_every_part_of_a_worker_gets_the_same_renderer():
    factory = _Factory()
    executors._init_worker({"spec": 1}, factory, None)
    try:
        a = executors._context("renders", _context_of("renders"))
        b = executors._context("composites", _context_of("composites"))
        assert a["renderer"] is b["renderer"] and factory.log == ["made"]
        assert a["backend"] == "pyrender"  # the wrapped factory's attributes, for spec_renderer's check
        assert executors._context("renders", _context_of("renders")) is a  # a context is made once
    finally:
        executors._close_worker()
    assert factory.log == ["made", "closed"]


def test_a_worker_that_rendered_nothing_closes_nothing():
    factory = _Factory()
    executors._init_worker({}, factory, None)
    executors._close_worker()
    assert factory.log == []
