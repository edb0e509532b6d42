"""One writer per data set: a lock file in the data set folder, holding the
writer's pid, host and start time.

A second writer on the same folder refuses with a message naming the holder.
A lock left by a process that is gone (on this host) is taken over with a
warning. The file is created atomically (``O_CREAT | O_EXCL``) and removed when
the writer ends, whether it succeeds or fails.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import time
from pathlib import Path

from pvnet_data.errors import DatasetError

__all__ = ["LOCK_FILE", "DatasetLock", "pid_alive"]

LOCK_FILE = ".pvnet-data.lock"
log = logging.getLogger(__name__)


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this host."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by another user
        return True
    return True


class DatasetLock:
    """``with DatasetLock(root):`` holds the lock of the data set folder ``root``."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.path = self.root / LOCK_FILE
        self._held = False

    def _try_create(self) -> bool:
        info = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%d %H:%M:%S")}
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            return False
        with os.fdopen(fd, "w") as f:
            json.dump(info, f)
        return True

    def acquire(self) -> "DatasetLock":
        self.root.mkdir(parents=True, exist_ok=True)
        for _ in range(3):
            if self._try_create():
                self._held = True
                return self
            try:
                holder = json.loads(self.path.read_text())
                pid, host = int(holder["pid"]), str(holder["host"])
            except FileNotFoundError:
                continue  # released meanwhile: try again
            except (ValueError, KeyError, TypeError):
                holder, pid, host = {}, -1, ""
            if host == socket.gethostname() and pid > 0 and pid_alive(pid):
                raise DatasetError(self.root, f"another pvnet-data (pid {pid} on {host}, since "
                                              f"{holder.get('started', '?')}) is writing this data set; wait for it to "
                                              "finish, or stop it, then run the command again")
            if host and host != socket.gethostname():
                raise DatasetError(self.root, f"is locked by pid {pid} on host {host} (since {holder.get('started')}); "
                                              f"if no command runs there any more, delete {self.path}")
            log.warning("%s: taking over a stale lock (pid %s on %s is gone)", self.path, pid, host or "?")
            self.path.unlink(missing_ok=True)
        raise DatasetError(self.root, f"cannot take the lock {self.path}")

    def release(self) -> None:
        if self._held:
            self.path.unlink(missing_ok=True)
            self._held = False

    def __enter__(self) -> "DatasetLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
