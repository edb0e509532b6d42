"""A tiny BOP models folder, written as BOP's format describes it
(models_info.json keyed by object id, obj_{id:06d}.ply in millimetres): object
1 a box with vertex colours (as T-LESS's and HB's models), object 2 a box
textured by the PNG its PLY's ``comment TextureFile`` names (as YCB-V's),
each side of each box one of two colours; and the checks that a rendered
distractor shows those colours, side by side, found by ray casting."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import trimesh

from raycast import raycast_faces

#: Object 1's vertex colours and object 2's texture colours: (class A sides, class B sides).
VERTEX_COLOURS = ((30, 200, 30), (200, 30, 200))  # green, magenta
TEXTURE_COLOURS = ((220, 30, 30), (30, 30, 220))  # red, blue
EXTENTS_MM = {1: (60.0, 30.0, 30.0), 2: (50.0, 40.0, 30.0)}


def box_sides(obj_id: int) -> trimesh.Trimesh:
    """Object ``obj_id``'s box in mm, each triangle with vertices of its own
    (as BOP's textured models, seams split), centred on the origin."""
    box = trimesh.creation.box(extents=EXTENTS_MM[obj_id])
    return trimesh.Trimesh(box.vertices[box.faces].reshape(-1, 3), np.arange(36).reshape(12, 3), process=False)


def side_class(mesh: trimesh.Trimesh) -> np.ndarray:
    """(F,) 0 for a triangle on a side facing x or z (class A), 1 facing y (class B)."""
    return (np.argmax(np.abs(mesh.face_normals), axis=1) == 1).astype(int)


def _ply(path: Path, mesh: trimesh.Trimesh, extra: list[str], values: np.ndarray, comment: str | None = None):
    v, n = mesh.vertices, mesh.vertex_normals
    head = ["ply", "format ascii 1.0", *([comment] if comment else []), f"element vertex {len(v)}",
            *[f"property float {a}" for a in ("x", "y", "z", "nx", "ny", "nz")], *extra,
            f"element face {len(mesh.faces)}", "property list uchar int vertex_indices", "end_header"]
    rows = [" ".join(f"{x:g}" for x in (*p, *q, *w)) for p, q, w in zip(v, n, values)]
    path.write_text("\n".join(head + rows + [f"3 {a} {b} {c}" for a, b, c in mesh.faces]) + "\n")


def write_bop_models(folder: Path) -> Path:
    """The tiny BOP models folder at ``folder`` (made), returned."""
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    info = {}
    coloured = box_sides(1)
    per_vertex = np.repeat(np.asarray(VERTEX_COLOURS)[side_class(coloured)], 3, axis=0)
    _ply(folder / "obj_000001.ply", coloured, [f"property uchar {c}" for c in ("red", "green", "blue")], per_vertex)
    textured = box_sides(2)
    # Class A triangles take their UVs in the texture's left half, class B in its right half.
    rng = np.random.default_rng(0)
    u = np.repeat(np.where(side_class(textured) == 0, 0.0, 0.5), 3) + rng.uniform(0.1, 0.4, 36)
    uv = np.stack([u, rng.uniform(0.1, 0.9, 36)], axis=1)
    _ply(folder / "obj_000002.ply", textured, ["property float texture_u", "property float texture_v"], uv,
         "comment TextureFile obj_000002.png")
    image = np.zeros((16, 16, 3), np.uint8)
    image[:, :8], image[:, 8:] = TEXTURE_COLOURS
    Image.fromarray(image).save(folder / "obj_000002.png")
    for obj_id in (1, 2):
        info[str(obj_id)] = {"diameter": float(np.linalg.norm(EXTENTS_MM[obj_id]))}
    (folder / "models_info.json").write_text(json.dumps(info))
    return folder


def shown_sides(face: np.ndarray, z: np.ndarray, depth: np.ndarray, sides: np.ndarray) -> list[np.ndarray]:
    """Per side class, the pixels where the distractor is the surface the
    stored ``depth`` shows (within 1 mm) and all four neighbours hit a
    triangle of the same class (no rims): (N,) boolean masks."""
    shown = (face >= 0) & (np.abs(depth - z) < 1e-3)
    cls = np.where(face >= 0, sides[np.maximum(face, 0)], -1)
    inner = np.zeros_like(shown)
    inner[1:-1, 1:-1] = np.all([cls[1:-1, 1:-1] == c for c in (cls[:-2, 1:-1], cls[2:, 1:-1], cls[1:-1, :-2],
                                                                 cls[1:-1, 2:])], axis=0)
    return [shown & inner & (cls == k) for k in (0, 1)]


def _hue_saturation(rgb) -> tuple[np.ndarray, np.ndarray]:
    """Hue (degrees) and saturation (0 to 1) of each of ``rgb`` (N, 3) uint8, by OpenCV."""
    rgb = np.asarray(rgb, np.float32).reshape(-1, 1, 3) / 255.0
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV).reshape(-1, 3) if len(rgb) else np.zeros((0, 3), np.float32)
    return hsv[:, 0], hsv[:, 1]


def nearest_colour(rgb: np.ndarray, colours) -> np.ndarray:
    """Per pixel of ``rgb`` (N, 3), the index of the colour among ``colours``
    nearest to it in hue, which neither the light's brightness nor the
    shader's tone curve moves; -1 for a pixel with too little colour to tell
    (saturation under 0.15: grey, as a mesh whose colours were lost is drawn,
    or white), or too dark (value under 0.1)."""
    hue, sat = _hue_saturation(rgb)
    ref, _ = _hue_saturation(colours)
    gap = np.abs((hue[:, None] - ref[None, :] + 180.0) % 360.0 - 180.0)
    dark = np.asarray(rgb).reshape(-1, 3).max(axis=1) < 0.1 * 255
    return np.where((sat >= 0.15) & ~dark, np.argmin(gap, axis=1), -1)


def tally_distractor(tally: dict, sample, obj_id: int, R, t) -> None:
    """Count in ``tally`` ((obj_id, side class) -> (pixels, in its colour))
    the pixels of ``sample`` where the BOP distractor ``obj_id``, posed (R, t)
    in the camera, is the surface shown, and those of them whose colour is its
    side's (vertex colour or texture) by :func:`nearest_colour` (a grey or
    dark pixel counts, in no colour); none of them may be annotated."""
    H, W = sample["mask"].shape
    mesh = box_sides(obj_id)
    mesh.apply_scale(0.001)  # BOP's millimetres in metres
    face, z = raycast_faces(mesh, R, t, sample["K"], W, H)
    colours = VERTEX_COLOURS if obj_id == 1 else TEXTURE_COLOURS
    for k, shown in enumerate(shown_sides(face, z, sample["depth"], side_class(mesh))):
        assert not np.any(sample["mask"][shown]), "a distractor's pixel is annotated"
        nearest = nearest_colour(sample["rgb"][shown], colours)
        n, ok = tally.get((obj_id, k), (0, 0))
        tally[(obj_id, k)] = (n + len(nearest), ok + int(np.count_nonzero(nearest == k)))


def assert_drawn_in_their_colours(tally: dict, least: int = 20, share: float = 0.9) -> None:
    """Both sides of both distractors showed (at least ``least`` pixels) and
    at least ``share`` of their pixels are in their side's colour."""
    assert sorted(tally) == [(1, 0), (1, 1), (2, 0), (2, 1)], tally
    for key, (n, ok) in tally.items():
        assert n >= least and ok >= share * n, (key, n, ok)
