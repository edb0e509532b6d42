"""Ray executor: the same shards as the local pool, on a local Ray instance the
test starts on loopback and stops; a worker that dies mid-shard is replaced and
leaves no half shard."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

ray = pytest.importorskip("ray", reason="the Ray executor needs the ray extra")

from pvnet_data import render_dataset  # noqa: E402
from pvnet_data.store.files import file_sha256  # noqa: E402
from pvnet_data.spec import load_spec  # noqa: E402
from pvnet_data.renderers import RendererFactory, create_renderer  # noqa: E402

from conftest import tiny_spec_dict  # noqa: E402

pytestmark = [pytest.mark.ray, pytest.mark.gl, pytest.mark.slow]


# Ray's workers cannot import this test module: ship its classes by value.
ray.cloudpickle.register_pickle_by_value(__import__(__name__))


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
             _node_ip_address="127.0.0.1")
    yield
    ray.shutdown()


def spec_at(tmp: Path, name: str):
    (tmp / f"{name}.yaml").write_text(yaml.safe_dump(tiny_spec_dict(tmp / name)))
    return load_spec(tmp / f"{name}.yaml")


def hashes(root):
    return {p.name: file_sha256(p) for p in sorted((root / "renders").glob("*.h5"))}


@dataclass(frozen=True)
class DiesOnce:
    """A renderer factory whose first renderer kills its process on the 3rd render."""

    marker: str

    def __call__(self):
        inner = create_renderer("osmesa", 1)
        first = not os.path.exists(self.marker)
        if first:
            open(self.marker, "w").close()
        count = {"n": 0}

        class R:
            def add_object(self, *a):
                inner.add_object(*a)

            def render(self, *a, **k):
                count["n"] += 1
                if first and count["n"] == 3:
                    os._exit(1)
                return inner.render(*a, **k)

            def close(self):
                inner.close()

        return R()


def test_same_shards_as_the_local_pool(local_ray, tmp_path):
    local = render_dataset(spec_at(tmp_path, "local"), RendererFactory("osmesa", 1), workers=2, progress=False)
    on_ray = render_dataset(spec_at(tmp_path, "ray"), RendererFactory("osmesa", 1), workers=2, progress=False,
                            executor="ray")
    assert hashes(on_ray) == hashes(local) and len(hashes(local)) == 3


def test_a_dead_worker_is_replaced_and_leaves_no_half_shard(local_ray, tmp_path):
    local = render_dataset(spec_at(tmp_path, "ref"), RendererFactory("osmesa", 1), workers=1, progress=False)
    out = render_dataset(spec_at(tmp_path, "dies"), DiesOnce(str(tmp_path / "died")), workers=2, progress=False,
                         executor="ray")
    assert (tmp_path / "died").exists()
    assert hashes(out) == hashes(local)
    assert not list((out / "renders").glob("*.tmp-*"))


def test_missing_ray_names_the_extra(monkeypatch, tmp_path):
    import sys

    from pvnet_data.errors import MissingDependencyError

    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    with pytest.raises(MissingDependencyError, match=r"pip install 'pvnet-data\[ray\]'"):
        render_dataset(spec_at(tmp_path, "none"), RendererFactory("osmesa", 1), workers=1, progress=False,
                       executor="ray")
