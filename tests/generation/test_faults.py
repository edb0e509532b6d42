"""Faults injected for real: killed and failing workers, Ctrl-C, damaged shards, a
full disk, a second writer. Every command either finishes or fails fast with a
clear message, and a rerun gives the data set an uninterrupted run gives."""

from __future__ import annotations

import json
import os
import pickle
import resource
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from pvnet_data import open_dataset
from pvnet_data.errors import (DatasetError, MissingDependencyError, ModelError, PvnetDataError, SpecError,
                               WorkerError)
from pvnet_data.store.files import file_sha256
from pvnet_data.store.lock import LOCK_FILE

from conftest import tiny_spec_dict

PVNET_DATA = str(Path(sys.executable).parent / "pvnet-data")  # the console script, as a user runs it
LONG = {"renders.count": 240, "output.shard_size": 4}  # 60 shards: seconds of work, time to inject a fault


def test_every_error_survives_pickling():
    errors = [SpecError("a.yaml", "renders.count", "expected an integer"), SpecError(None, "", "plain"),
              ModelError("m.ply", "no faces"), DatasetError("/d/scene_gt.json", "entry 0[0]: missing 'obj_id'"),
              MissingDependencyError("needs ray"), PvnetDataError("plain"),
              WorkerError("/out/renders", "renders/000007", "RuntimeError: boom", "Traceback ...")]
    for err in errors:
        back = pickle.loads(pickle.dumps(err))
        assert type(back) is type(err) and str(back) == str(err) and vars(back) == vars(err)


def _spec(tmp_path: Path, name: str, **changes) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / name, **changes), sort_keys=False))
    return path


def _render(spec: Path, *args, **popen) -> subprocess.Popen:
    return subprocess.Popen([PVNET_DATA, "render", str(spec), "--gl", "osmesa", "--quiet", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def _shards(root: Path) -> dict[str, str]:
    return {p.name: file_sha256(p) for p in sorted((root / "renders").glob("shard-*.h5"))}


@pytest.fixture(scope="module")
def reference(make_dataset):
    """The uninterrupted data set every faulty run must end up equal to."""
    return make_dataset("faults-ref", **LONG)


def _wait_for_shards(root: Path, proc: subprocess.Popen, n: int = 1, timeout: float = 120) -> None:
    end = time.time() + timeout
    while len(list((root / "renders").glob("shard-*.h5"))) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.time() < end, "no shard appeared"
        time.sleep(0.05)


def _children(pid: int) -> list[int]:
    """Pool workers of process ``pid``, from /proc: spawned interpreters it
    started, or processes forked by its fork server."""
    procs = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            procs[int(stat.parent.name)] = (int(fields[1]), (stat.parent / "cmdline").read_bytes())
        except (OSError, ValueError):
            continue
    servers = {p for p, (parent, cmd) in procs.items() if parent == pid and b"forkserver" in cmd}
    return sorted(p for p, (parent, cmd) in procs.items()
                  if (parent == pid and b"spawn_main" in cmd) or parent in servers)


@pytest.mark.slow
@pytest.mark.gl
def test_a_killed_pool_worker_is_replaced_and_its_shard_made_again(tmp_path, reference):
    spec = _spec(tmp_path, "killed", **LONG)
    proc = _render(spec, "--workers", "2")
    _wait_for_shards(tmp_path / "killed", proc)
    workers = _children(proc.pid)
    assert workers, "no pool worker found"
    os.kill(workers[0], signal.SIGKILL)  # as the OOM killer does
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 0, err
    assert "a worker died" in err and "making them again" in err
    assert _shards(tmp_path / "killed") == _shards(reference)
    assert not list((tmp_path / "killed" / "renders").glob("*.tmp-*"))
    assert open_dataset(tmp_path / "killed").manifest.parts["renders"].complete


def _bop_with_bad_rotation(make_dataset, tmp_path) -> Path:
    from pvnet_data import export_bop
    from pvnet_data.renderers import RendererFactory

    src = make_dataset("faults-bop", **{"renders.count": 6})
    bop = export_bop(src, tmp_path / "bop", RendererFactory("osmesa", 1), progress=False)
    gt_path = bop / "train" / "000001" / "scene_gt.json"
    gt = json.loads(gt_path.read_text())
    gt["0"][0]["cam_R_m2c"] = [1, 0, 0]
    gt_path.write_text(json.dumps(gt))
    return bop


@pytest.mark.gl
def test_an_error_in_a_worker_reaches_the_user_as_with_one_worker(make_dataset, tmp_path):
    bop = _bop_with_bad_rotation(make_dataset, tmp_path)
    expected = "scene_gt.json: entry 0[0]: cam_R_m2c has 3 numbers, expected 9"
    for workers in ("1", "2"):
        proc = subprocess.run([PVNET_DATA, "import", "bop", str(bop), "--split", "train", "--workers", workers,
                               "--shard-size", "2", "--out", str(tmp_path / f"in{workers}"), "--quiet", "--gl",
                               "osmesa"], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, proc.stderr
        assert expected in proc.stderr and "Traceback" not in proc.stderr


@dataclass(frozen=True)
class CrashingFactory:
    """A renderer that raises on its n-th render, as a mesh that crashes OpenGL would."""

    fail_at: int

    def __call__(self):
        from pvnet_data.renderers import create_renderer

        inner, calls, fail_at = create_renderer("osmesa", 1), [0], self.fail_at

        class Crashing:
            def add_object(self, *a):
                inner.add_object(*a)

            def render(self, *a, **k):
                calls[0] += 1
                if calls[0] == fail_at:
                    raise RuntimeError("GL_OUT_OF_MEMORY in glDrawElements")
                return inner.render(*a, **k)

            def close(self):
                inner.close()

        return Crashing()


@dataclass(frozen=True)
class DyingFactory:
    """A renderer whose process is killed at its second render, every time."""

    def __call__(self):
        from pvnet_data.renderers import create_renderer

        inner, calls = create_renderer("osmesa", 1), [0]

        class Dying:
            def add_object(self, *a):
                inner.add_object(*a)

            def render(self, *a, **k):
                calls[0] += 1
                if calls[0] == 2:
                    os.kill(os.getpid(), signal.SIGKILL)
                return inner.render(*a, **k)

            def close(self):
                inner.close()

        return Dying()


@pytest.mark.gl
def test_a_shard_whose_worker_always_dies_stops_the_job_naming_it(tmp_path):
    from pvnet_data import load_spec, render_dataset

    spec = load_spec(_spec(tmp_path, "dying", **{"renders.count": 8, "output.shard_size": 4}))
    start = time.time()
    with pytest.raises(DatasetError, match=r"renders: shard \d: its worker died 3 times \(last by SIGKILL\)"):
        render_dataset(spec, DyingFactory(), workers=2, progress=False)
    assert time.time() - start < 120
    assert not list((tmp_path / "dying" / "renders").glob("*.tmp-*"))


@pytest.mark.gl
def test_a_crash_in_the_renderer_names_the_sample(tmp_path):
    """A renderer that raises, with the default worker count and with one: the
    error names the part and the sample, and no half shard is left."""
    from pvnet_data import load_spec, render_dataset

    for workers in (2, 1):
        spec = load_spec(_spec(tmp_path, f"crash{workers}", **{"renders.count": 12}))
        with pytest.raises(WorkerError, match=r"renders: sample renders/0000\d\d: RuntimeError: GL_OUT_OF_MEMORY"):
            render_dataset(spec, CrashingFactory(fail_at=3), workers=workers, progress=False)
        assert not list((tmp_path / f"crash{workers}" / "renders").glob("*.tmp-*"))


@pytest.mark.gl
def test_a_crash_while_truncating_names_the_sample(make_dataset, tmp_path):
    """truncate runs on the same executor: a renderer crash in one of its workers
    reaches the user with the sample."""
    from pvnet_data import TruncateSettings, truncate_dataset

    # Objects nearer than the image is wide: every one crosses the border, so that
    # its whole silhouette must be rendered (a wholly visible one is read from its mask).
    src = make_dataset("faults-trunc", renders={"count": 8, "viewpoints": {"distance_m": [0.06, 0.07]}})
    assert all(open_dataset(src).instance_table()["visib_fract"] < 1.0)
    settings = TruncateSettings(source=src, out=tmp_path / "t", size=(64, 64), shard_size=2)
    with pytest.raises(WorkerError, match=r"truncated: sample truncated/0000\d\d: RuntimeError: GL_OUT_OF_MEMORY"):
        truncate_dataset(settings, CrashingFactory(fail_at=2), workers=2, progress=False)
    assert not list((tmp_path / "t" / "truncated").glob("*.tmp-*"))


@pytest.mark.slow
@pytest.mark.gl
def test_ctrl_c_stops_every_worker_and_the_run_resumes(tmp_path, reference):
    spec = _spec(tmp_path, "sigint", **LONG)
    proc = _render(spec, "--workers", "2", start_new_session=True)
    _wait_for_shards(tmp_path / "sigint", proc)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal sends to the whole group on Ctrl-C
    start = time.time()
    out, err = proc.communicate(timeout=30)
    assert time.time() - start < 10 and proc.returncode != 0
    assert "interrupted" in err and "rerun the same command" in err
    end = time.time() + 10
    while True:  # every worker has gone
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        assert time.time() < end, "workers left running after Ctrl-C"
        time.sleep(0.1)
    rerun = _render(spec, "--workers", "2")
    assert rerun.wait(timeout=180) == 0, rerun.communicate()
    assert _shards(tmp_path / "sigint") == _shards(reference)


@pytest.mark.gl
def test_damaged_shards_are_found_and_made_again(tmp_path, reference):
    root = tmp_path / "damaged"
    shutil.copytree(reference, root)
    spec = _spec(tmp_path, "damaged", **LONG)
    first, second = sorted((root / "renders").glob("shard-*.h5"))[:2]
    data = bytearray(first.read_bytes())
    data[len(data) // 2] ^= 0xFF
    first.write_bytes(bytes(data))  # a flipped bit
    second.write_bytes(second.read_bytes()[:second.stat().st_size // 2])  # a truncated copy
    check = subprocess.run([PVNET_DATA, "inspect", str(root), "--verify"], capture_output=True, text=True, timeout=60)
    assert check.returncode == 2 and first.name in check.stderr and second.name in check.stderr
    rerun = _render(spec, "--workers", "1")
    out, err = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, err
    assert _shards(root) == _shards(reference)


def _small_files(limit: int):
    def limit_file_size():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG, as on a full disk
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return limit_file_size


@pytest.mark.gl
def test_a_full_disk_fails_clearly_and_the_rerun_completes(tmp_path, make_dataset):
    changes = {"renders.count": 48, "output.shard_size": 24}  # shards of about 600 kB, a model of 330 kB
    reference = make_dataset("faults-disk", **changes)
    spec = _spec(tmp_path, "disk", **changes)
    proc = _render(spec, "--workers", "2", preexec_fn=_small_files(450_000))
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, err
    assert "cannot write this shard" in err and "disk full" in err and "Traceback" not in err
    root = tmp_path / "disk"
    # No shard fitted: the run made no sample, so it leaves no folder (nor a temporary file or a lock).
    assert not root.exists(), (sorted(str(p.relative_to(root)) for p in root.rglob("*")), err)
    rerun = _render(spec, "--workers", "2")
    assert rerun.wait(timeout=120) == 0, rerun.communicate()
    assert _shards(root) == _shards(reference)


@pytest.mark.gl
def test_one_writer_per_data_set(tmp_path):
    spec = _spec(tmp_path, "locked", **{"renders.count": 4})
    root = tmp_path / "locked"
    root.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        import socket

        (root / LOCK_FILE).write_text(json.dumps({"pid": holder.pid, "host": socket.gethostname(),
                                                  "started": "2026-12-14 10:00:00"}))
        proc = subprocess.run([PVNET_DATA, "render", str(spec), "--workers", "1", "--quiet", "--gl", "osmesa"],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2
        assert f"another pvnet-data (pid {holder.pid}" in proc.stderr
    finally:
        holder.kill()
        holder.wait()
    # The holder is gone: its lock is stale, taken over with a warning.
    proc = subprocess.run([PVNET_DATA, "render", str(spec), "--workers", "1", "--quiet", "--gl", "osmesa"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "stale lock" in proc.stderr and not (root / LOCK_FILE).exists()
