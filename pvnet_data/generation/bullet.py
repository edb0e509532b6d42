"""What talking to pybullet takes beyond its API: importing it without its
build-time line in the command's output, and convex shapes that it does not
keep in memory after the scene (physics itself is :mod:`pvnet_data.generation.physics`)."""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import os
import shutil
import sys
import tempfile
from contextlib import contextmanager

import numpy as np
import trimesh
from trimesh.exchange.obj import export_obj

from pvnet_data.errors import MissingDependencyError

__all__ = ["INSTALL_HINT", "OBJ_DIGITS", "load_pybullet", "hull_shape", "quiet_stdout"]

INSTALL_HINT = "pip install 'pvnet-data[scenes]'"


def load_pybullet():
    """pybullet, imported quietly; a missing one is an error with the install command."""
    try:
        with quiet_stdout():  # its build time, printed as it loads
            import pybullet
    except ImportError:
        raise MissingDependencyError(f"physically placed scenes need pybullet: {INSTALL_HINT}") from None
    return pybullet


@contextmanager
def quiet_stdout():
    """The process's standard output and error (file descriptors 1 and 2) to
    /dev/null while open: pybullet's C code prints its build time there when
    it loads, into the middle of a command's output and progress bars."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        ctypes.CDLL(None).fflush(None)  # C's buffered output, while it still goes to /dev/null
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


_HULLS: list[str] = []  # the folder hull files are written in, one per process


#: Decimals of the hull files' coordinates (metres), as trimesh writes them.
OBJ_DIGITS = 17


def hull_shape(p, cid, vertices: np.ndarray, faces: np.ndarray) -> int:
    """pybullet's convex collision shape of a convex hull: ``vertices`` (V, 3)
    float64 metres, ``faces`` (F, 3) indices into them (the hull's own, as
    :class:`~pvnet_data.generation.physics.CollisionShape` keeps them).

    pybullet 3.2.7 keeps what it is handed: given as a list (``vertices=``),
    a reference to every vertex list, never let go (400 KiB a scene that a
    long run never got back); read from a file, the mesh in a cache of its
    own keyed by the file's name, never emptied. So the hull goes in as an OBJ
    file (trimesh's writer) named after its digest: a mesh seen before (every
    scene's objects) is the cache's entry again, and only new shapes (each
    scene's primitives, a few kilobytes) are added. The file is removed once read.
    pybullet builds its hull again from the faces' corners, so the faces' order
    and winding do not change the simulation: a drop is bit for bit the one
    of every digit (``repr``) and qhull's faces of the vertices again
    (tests/generation/test_bullet.py)."""
    v = np.ascontiguousarray(vertices, np.float64)
    f = np.ascontiguousarray(faces, np.int64)
    if not _HULLS:
        _HULLS.append(tempfile.mkdtemp(prefix="pvnet-data-hulls-"))
        atexit.register(shutil.rmtree, _HULLS[0], True)
    path = os.path.join(_HULLS[0], hashlib.sha256(v.tobytes() + f.tobytes()).hexdigest()[:32] + ".obj")
    text = export_obj(trimesh.Trimesh(v, f, process=False), include_normals=False, include_color=False,
                      include_texture=False, digits=OBJ_DIGITS, header=None)
    with open(path, "w") as out:
        out.write(text)
    try:
        return p.createCollisionShape(p.GEOM_MESH, fileName=path, physicsClientId=cid)
    finally:
        os.unlink(path)
