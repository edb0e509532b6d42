"""The spec hash decides whether a run resumes: it must count what decides the
samples and nothing else, and keep the hashes of data sets made by earlier
releases. Those hashes are stored (tests/data/released_spec_hashes.json, made
at a released commit), not computed here again by the rule under test."""

from __future__ import annotations

import json

import pytest

from conftest import REPO
from pvnet_data.spec import load_spec, spec_hash

RELEASED = json.loads((REPO / "tests" / "data" / "released_spec_hashes.json").read_text())


def _hash(entry: dict) -> str:
    return spec_hash(load_spec(REPO / entry["spec"], entry["set"]), RELEASED["assets"])


@pytest.mark.parametrize("entry", RELEASED["keep"], ids=lambda e: " ".join([e["spec"], *e["set"]]))
def test_data_sets_of_the_last_release_keep_their_hash(entry):
    assert _hash(entry) == entry["hash"], f"a data set made at {RELEASED['commit']} from this spec would not resume"


@pytest.mark.parametrize("entry", RELEASED["changed"], ids=lambda e: " ".join([e["spec"], *e["set"]]))
def test_hashes_changed_on_purpose_hash_as_what_they_make(entry):
    now = _hash(entry)
    assert now != entry["released_hash"]
    assert now == _hash(entry["now_as"]), entry["why"]


def test_only_what_decides_a_sample_is_hashed(write_spec):
    plain = spec_hash(load_spec(write_spec()), {})
    # Cycles' settings under pyrender decide nothing.
    assert spec_hash(load_spec(write_spec("a.yaml", **{"cycles.samples": 8, "cycles.seed": 3})), {}) == plain
    cycles = spec_hash(load_spec(write_spec("b.yaml", **{"renders.renderer": "cycles"})), {})
    assert cycles != plain
    # Under Cycles they do, all but the thread count.
    assert spec_hash(load_spec(write_spec("c.yaml", **{"renders.renderer": "cycles", "cycles.threads": 3})),
                     {}) == cycles
    assert spec_hash(load_spec(write_spec("d.yaml", **{"renders.renderer": "cycles", "cycles.samples": 8})),
                     {}) != cycles
    # The assets' digests count.
    assert spec_hash(load_spec(write_spec()), {"obj_1": "x"}) != plain


def test_hash_ignores_output_dir_but_not_content(write_spec):
    path = write_spec()
    a = load_spec(path)
    b = load_spec(path, ["output.dir=/elsewhere"])
    c = load_spec(path, ["seed=8"])
    assets = {"obj_1": "x"}
    assert spec_hash(a, assets) == spec_hash(b, assets)
    assert spec_hash(a, assets) != spec_hash(c, assets)
    assert spec_hash(a, assets) != spec_hash(a, {"obj_1": "y"})


def test_the_shading_and_later_lighting_fields_count(write_spec):
    spec = load_spec(write_spec(**{"composites.count": 2}))
    phong = load_spec(write_spec("phong.yaml", **{"composites.count": 2, "renders.shading": "phong"}))
    assert spec_hash(phong, {"a": "1"}) != spec_hash(spec, {"a": "1"})
    other = load_spec(write_spec("later.yaml", **{"composites.count": 2, "renders.lighting.environment": 1.0}))
    assert spec_hash(other, {"a": "1"}) != spec_hash(spec, {"a": "1"})
