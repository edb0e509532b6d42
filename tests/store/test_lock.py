"""One writer per data set (pvnet_data.store.lock): the lock file holds the
writer's pid and host, a second writer is refused naming the holder, a lock
left by a process that is gone is taken over, one from another host is not,
and the lock goes when the writer ends, whether it succeeds or fails."""

from __future__ import annotations

import json
import logging
import os
import socket
import subprocess
import sys

import pytest

from pvnet_data.errors import DatasetError
from pvnet_data.store.lock import LOCK_FILE, DatasetLock, pid_alive


def _gone_pid() -> int:
    """The pid of a process that has ended (and been waited for)."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _write_lock(root, pid, host, started="2026-01-01 00:00:00"):
    root.mkdir(parents=True, exist_ok=True)
    (root / LOCK_FILE).write_text(json.dumps({"pid": pid, "host": host, "started": started}))


def test_pid_alive_tells_a_running_process_from_an_ended_one():
    assert pid_alive(os.getpid())
    assert not pid_alive(_gone_pid())


def test_the_lock_file_names_this_process_and_goes_at_the_end(tmp_path):
    root = tmp_path / "data"  # made if missing
    with DatasetLock(root) as lock:
        held = json.loads((root / LOCK_FILE).read_text())
        assert lock.path == root / LOCK_FILE
        assert held["pid"] == os.getpid() and held["host"] == socket.gethostname() and held["started"]
    assert not (root / LOCK_FILE).exists()
    with pytest.raises(RuntimeError, match="boom"):
        with DatasetLock(root):
            raise RuntimeError("boom")
    assert not (root / LOCK_FILE).exists()  # released on failure too


def test_a_second_writer_is_refused_naming_the_first(tmp_path):
    with DatasetLock(tmp_path):
        with pytest.raises(DatasetError) as e:
            DatasetLock(tmp_path).acquire()
        assert f"another pvnet-data (pid {os.getpid()} on {socket.gethostname()}, since " in str(e.value)
        assert (tmp_path / LOCK_FILE).exists()  # the refused writer leaves the holder's lock alone
    assert not (tmp_path / LOCK_FILE).exists()


def test_a_release_by_a_writer_that_never_held_the_lock_leaves_it(tmp_path):
    with DatasetLock(tmp_path):
        DatasetLock(tmp_path).release()
        assert (tmp_path / LOCK_FILE).exists()


def test_a_stale_lock_on_this_host_is_taken_over_with_a_warning(tmp_path, caplog):
    pid = _gone_pid()
    _write_lock(tmp_path, pid, socket.gethostname())
    with caplog.at_level(logging.WARNING, logger="pvnet_data.store.lock"):
        with DatasetLock(tmp_path):
            assert json.loads((tmp_path / LOCK_FILE).read_text())["pid"] == os.getpid()
    assert f"taking over a stale lock (pid {pid} on {socket.gethostname()} is gone)" in caplog.text


def test_an_unreadable_lock_file_is_taken_over(tmp_path, caplog):
    (tmp_path / LOCK_FILE).write_text("{half a lock")
    with caplog.at_level(logging.WARNING, logger="pvnet_data.store.lock"):
        with DatasetLock(tmp_path):
            assert json.loads((tmp_path / LOCK_FILE).read_text())["pid"] == os.getpid()
    assert "stale lock (pid -1 on ? is gone)" in caplog.text


def test_a_lock_from_another_host_is_not_taken(tmp_path):
    """Whether a pid on another host still runs cannot be told from here."""
    _write_lock(tmp_path, 12345, "elsewhere.example", started="2026-02-03 04:05:06")
    with pytest.raises(DatasetError) as e:
        DatasetLock(tmp_path).acquire()
    assert "is locked by pid 12345 on host elsewhere.example (since 2026-02-03 04:05:06)" in str(e.value)
    assert f"delete {tmp_path / LOCK_FILE}" in str(e.value)
    assert json.loads((tmp_path / LOCK_FILE).read_text())["host"] == "elsewhere.example"
