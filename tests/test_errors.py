"""The user's errors (pvnet_data.errors): each says where and what in one line,
is a PvnetDataError, and survives pickling with every field (an error raised in
a worker reaches the user as it does in one process, through a real process
pool here); pydantic's errors in the spec's words."""

from __future__ import annotations

import pickle
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pydantic
import pytest

from pvnet_data.errors import (DatasetError, MissingDependencyError, ModelError, OutputError, PvnetDataError,
                               SpecError, WorkerError, validation_field, validation_message)

ERRORS = [
    (SpecError("s.yaml", "camera.width", "expected an integer"), "s.yaml: camera.width: expected an integer"),
    (SpecError(None, "--set a=1", "expected KEY=VALUE"), "--set a=1: expected KEY=VALUE"),
    (SpecError(Path("s.yaml"), "", "spec file not found"), "s.yaml: spec file not found"),
    (ModelError(Path("m.ply"), "no faces"), "m.ply: no faces"),
    (DatasetError("/d", "no dataset.json here"), "/d: no dataset.json here"),
    (OutputError("/o", "is an input"), "/o: is an input"),
    (MissingDependencyError("install pvnet-data[ray]"), "install pvnet-data[ray]"),
    (WorkerError("/d/renders", "renders/000004", "RuntimeError: boom", "Traceback ..."),
     "/d/renders: sample renders/000004: RuntimeError: boom"),
]


def _raise(error):
    raise error


@pytest.mark.parametrize("error, text", ERRORS, ids=lambda e: type(e).__name__ if isinstance(e, Exception) else "")
def test_each_error_says_where_and_what_and_survives_pickling(error, text):
    assert str(error) == text and isinstance(error, PvnetDataError)
    back = pickle.loads(pickle.dumps(error))
    assert type(back) is type(error) and str(back) == text and vars(back) == vars(error)


def test_an_error_raised_in_a_worker_process_arrives_whole():
    error = WorkerError("/d/renders", "renders/000004", "RuntimeError: boom", "Traceback (most recent call last): x")
    with ProcessPoolExecutor(1) as pool:
        with pytest.raises(WorkerError) as got:
            pool.submit(_raise, error).result()
        with pytest.raises(SpecError) as spec:
            pool.submit(_raise, SpecError("s.yaml", "seed", "expected a number")).result()
    assert got.value.traceback == error.traceback and str(got.value) == str(error)
    assert (spec.value.file, spec.value.field, spec.value.message) == ("s.yaml", "seed", "expected a number")
    assert ModelError("m.ply", "x").file == "m.ply"


class _Probe(pydantic.BaseModel):
    model_config = pydantic.ConfigDict(extra="forbid")
    width: int = pydantic.Field(ge=8)
    sizes: list[tuple[int, int]] = []
    name: str


def _errors(**data) -> list[dict]:
    with pytest.raises(pydantic.ValidationError) as e:
        _Probe(**data)
    return e.value.errors()


def test_pydantic_locations_are_written_as_a_spec_writes_them():
    (err,) = _errors(width=10, name="x", sizes=[[1, 2], [3, "a"]])
    assert validation_field(err["loc"]) == "sizes[1][1]"
    assert validation_field(("objects", 0, "function-after", "mesh")) == "objects[0].mesh"
    assert validation_field(("renders", "tuple", "count")) == "renders.count"


def test_pydantic_messages_are_said_in_the_spec_errors_words():
    by_field = {validation_field(e["loc"]): validation_message(e) for e in _errors(width=3, colour=1)}
    assert by_field == {"width": "input should be greater than or equal to 8, got 3",
                        "name": "missing required field",
                        "colour": "unknown key (check its spelling; docs/spec.md lists the fields)"}
