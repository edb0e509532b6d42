"""Built-in assets made from code: the demo object and procedural backgrounds.

Nothing here reads files or the network, so the demo recipe and the tests run
on a fresh machine. The demo object shipped in ``recipes/assets/`` is written
by ``python -m pvnet_data.assets.synthetic recipes/assets``; regenerating it gives the
same bytes.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

__all__ = ["demo_mesh", "demo_texture", "write_demo_object", "procedural_background"]


def _demo_radius(directions: np.ndarray) -> np.ndarray:
    """Radius (metres) of the demo object along unit ``directions`` (N, 3).

    An asymmetric, duck-like blob: an ellipsoidal body, a head bump up and to
    the front, a tail bump behind and a flattened bottom. No rotation maps it
    onto itself, so its pose is unambiguous.
    """
    x, y, z = directions[:, 0], directions[:, 1], directions[:, 2]
    axes = np.array([0.050, 0.034, 0.030])
    body = 1.0 / np.sqrt((x / axes[0]) ** 2 + (y / axes[1]) ** 2 + (z / axes[2]) ** 2)

    def bump(centre, width, height):
        c = np.asarray(centre, dtype=np.float64)
        c = c / np.linalg.norm(c)
        return height * np.exp((directions @ c - 1.0) / width)

    head = bump([0.55, 0.0, 0.85], 0.035, 0.030)
    tail = bump([-0.9, 0.0, 0.45], 0.02, 0.012)
    beak = bump([0.95, 0.0, 0.35], 0.004, 0.012)
    flat = np.where(z < -0.6, (z + 0.6) * 0.02, 0.0)
    return body + head + tail + beak + flat


def demo_mesh(rows: int = 64, cols: int = 96):
    """The demo object as ``(vertices (V, 3) m, faces (F, 3), uv (V, 2))``.

    A latitude-longitude grid (one seam column duplicated so that the texture
    wraps), with single triangles at the poles: ``2 * rows * cols - 2 * cols``
    faces (12,096 by default).
    """
    theta = np.linspace(0.0, np.pi, rows + 1)  # polar angle from +z
    phi = np.linspace(0.0, 2.0 * np.pi, cols + 1)  # seam column duplicated
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    dirs = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    dirs = dirs.reshape(-1, 3)
    vertices = dirs * _demo_radius(dirs)[:, None]
    uv = np.stack([ph.ravel() / (2 * np.pi), 1.0 - th.ravel() / np.pi], -1)

    faces = []
    idx = np.arange((rows + 1) * (cols + 1)).reshape(rows + 1, cols + 1)
    for r in range(rows):
        a, b = idx[r, :-1], idx[r, 1:]
        c, d = idx[r + 1, :-1], idx[r + 1, 1:]
        if r > 0:  # the triangle (a, c, b) collapses at the north pole
            faces.append(np.stack([a, c, b], -1))
        if r < rows - 1:  # the triangle (b, c, d) collapses at the south pole
            faces.append(np.stack([b, c, d], -1))
    faces = np.concatenate(faces).astype(np.int64)
    return vertices, faces, uv


def demo_texture(size: int = 256) -> np.ndarray:
    """An RGB texture (size, size, 3) uint8: hue bands, a checker and a stripe,
    so that every side of the object looks different."""
    v, u = np.mgrid[0:size, 0:size] / float(size)
    hue = (u + 0.15 * np.sin(2 * np.pi * v)) % 1.0
    rgb = np.stack([0.5 + 0.5 * np.cos(2 * np.pi * (hue - s)) for s in (0.0, 1 / 3, 2 / 3)], -1)
    checker = ((np.floor(u * 12) + np.floor(v * 8)) % 2) * 0.35 + 0.65
    rgb = rgb * checker[..., None]
    stripe = np.abs(v - 0.55) < 0.03
    rgb[stripe] = [0.1, 0.1, 0.1]
    return np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)


def write_demo_object(folder: str | Path) -> Path:
    """Write ``demo_object.obj`` with its ``.mtl`` and ``.png`` texture into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    vertices, faces, uv = demo_mesh()
    lines = ["# pvnet-data demo object (metres), written by pvnet_data.assets.synthetic",
             "mtllib demo_object.mtl", "o demo_object"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in uv]
    lines.append("usemtl demo_material")
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in faces + 1]
    path = folder / "demo_object.obj"
    path.write_text("\n".join(lines) + "\n")
    (folder / "demo_object.mtl").write_text(
        "newmtl demo_material\nKa 1 1 1\nKd 1 1 1\nKs 0.1 0.1 0.1\nNs 20\nmap_Kd demo_object.png\n")
    cv2.imwrite(str(folder / "demo_object.png"), demo_texture()[..., ::-1])
    return path


def procedural_background(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """A random cluttered background (height, width, 3) uint8 RGB, drawn from ``rng``.

    A grainy colour gradient with random rectangles, ellipses and lines: enough
    texture and colour variety that a network cannot learn the object from a
    plain backdrop. Used when a spec gives no background folder. Drawn at half
    the size and scaled up (which also softens it), about 3 ms at 640x480.

    The image is drawn in BGR order (every step works per channel, so the
    pixels are those of an RGB drawing) and returned as an RGB *view* of that
    buffer (``bgr[..., ::-1]``): encoding it with OpenCV then needs no
    channel-reordering copy. Copy it for a C-contiguous RGB array.
    """
    sw, sh = max(2, (width + 1) // 2), max(2, (height + 1) // 2)
    gw, gh = max(2, sw // 8), max(2, sh // 8)  # a linear gradient scales up exactly
    xx = np.arange(gw, dtype=np.float32)[None, :] / gw
    yy = np.arange(gh, dtype=np.float32)[:, None] / gh
    c0, c1 = rng.uniform(0, 255, size=(2, 3)).astype(np.float32)[:, ::-1]  # BGR
    angle = rng.uniform(0, 2 * np.pi)
    ramp = np.float32(np.cos(angle)) * xx + np.float32(np.sin(angle)) * yy
    ramp = (ramp - ramp.min()) / max(float(np.ptp(ramp)), 1e-6)
    gradient = cv2.resize(c0 + (c1 - c0) * ramp[..., None], (sw, sh), interpolation=cv2.INTER_LINEAR)
    grain = rng.standard_normal((max(1, sh // 2), max(1, sw // 2), 3), dtype=np.float32)
    grain *= np.float32(rng.uniform(2, 12))
    grain = cv2.resize(np.ascontiguousarray(grain[..., ::-1]), (sw, sh), interpolation=cv2.INTER_NEAREST)
    gradient += grain
    np.clip(gradient, 0, 255, out=gradient)
    img = gradient.astype(np.uint8)
    for _ in range(int(rng.integers(8, 25))):
        color = tuple(int(c) for c in rng.integers(0, 256, size=3)[::-1])  # BGR
        kind = int(rng.integers(0, 3))
        x0, y0 = int(rng.integers(-sw // 4, sw)), int(rng.integers(-sh // 4, sh))
        if kind == 0:
            w, h = int(rng.integers(5, max(6, sw // 2))), int(rng.integers(5, max(6, sh // 2)))
            cv2.rectangle(img, (x0, y0), (x0 + w, y0 + h), color, -1)
        elif kind == 1:
            axes = (int(rng.integers(3, max(4, sw // 4))), int(rng.integers(3, max(4, sh // 4))))
            cv2.ellipse(img, (x0, y0), axes, float(rng.uniform(0, 180)), 0, 360, color, -1)
        else:
            x1, y1 = int(rng.integers(0, sw)), int(rng.integers(0, sh))
            cv2.line(img, (x0, y0), (x1, y1), color, int(rng.integers(1, 5)))
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_LINEAR)[..., ::-1]


if __name__ == "__main__":
    out = write_demo_object(sys.argv[1] if len(sys.argv) > 1 else "recipes/assets")
    print(f"wrote {out}")
