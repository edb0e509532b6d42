"""Object models: mesh loading in metres, and the model info every consumer needs.

``load_model(path, units)`` reads ``.ply`` (LINEMOD and BOP models, vertex
colours), ``.obj`` with ``.mtl`` textures and ``.glb``/``.gltf`` through
trimesh, scales to metres and computes :class:`ModelInfo`: the exact diameter,
the 3D bounding box and its centre, and the FPS keypoints.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from pvnet_data.assets.model_cache import cached_arrays
from pvnet_data.errors import ModelError
from pvnet_data.geometry import bbox_corners
from pvnet_data.keypoints import surface_keypoints
from pvnet_data.spec import MESH_SUFFIXES
from pvnet_data.spec.bop import bop_model_file, ply_texture_name, read_models_info
from pvnet_data.store.files import atomic_path, listing_digest

__all__ = ["UNIT_SCALE", "MESH_SUFFIXES", "ModelInfo", "ObjectModel", "hull_points", "exact_diameter",
           "load_mesh", "load_model", "spec_models", "vertex_colors", "model_ply_bytes", "write_ply",
           "model_from_dataset", "scale_symmetries", "symmetries_in_metres", "spec_symmetries", "mesh_files",
           "load_distractors", "spec_distractors", "distractors_digest"]

#: Metres per unit of a mesh file.
UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: Mesh files that trimesh reads here.


@dataclass(frozen=True)
class ModelInfo:
    """What consumers know of an object, all in metres, in the object frame."""

    obj_id: int
    name: str
    diameter: float  #: largest distance between two vertices
    bbox_min: np.ndarray  #: (3,)
    bbox_size: np.ndarray  #: (3,)
    corners_3d: np.ndarray  #: (8, 3), see :func:`pvnet_data.geometry.bbox_corners`
    center_3d: np.ndarray  #: (3,) centre of the bounding box
    keypoints_3d: np.ndarray  #: (K+1, 3) FPS keypoints, the centre last
    symmetric: bool = False
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "obj_id": self.obj_id, "name": self.name, "diameter": self.diameter,
            "bbox_min": self.bbox_min.tolist(), "bbox_size": self.bbox_size.tolist(),
            "corners_3d": self.corners_3d.tolist(), "center_3d": self.center_3d.tolist(),
            "keypoints_3d": self.keypoints_3d.tolist(), "symmetric": self.symmetric, **self.extra,
        }

    @classmethod
    def from_json(cls, d: dict) -> "ModelInfo":
        known = {"obj_id", "name", "diameter", "bbox_min", "bbox_size", "corners_3d", "center_3d",
                 "keypoints_3d", "symmetric"}
        arr = lambda k: np.asarray(d[k], dtype=np.float64)  # noqa: E731
        return cls(obj_id=int(d["obj_id"]), name=str(d["name"]), diameter=float(d["diameter"]),
                   bbox_min=arr("bbox_min"), bbox_size=arr("bbox_size"), corners_3d=arr("corners_3d"),
                   center_3d=arr("center_3d"), keypoints_3d=arr("keypoints_3d"),
                   symmetric=bool(d.get("symmetric", False)),
                   extra={k: v for k, v in d.items() if k not in known})


@dataclass(frozen=True)
class ObjectModel:
    """A loaded mesh (a ``trimesh.Trimesh`` in metres, visuals kept) and its info."""

    mesh: object
    info: ModelInfo
    digest: str  #: hash of the geometry and appearance as loaded
    hull_vertices: np.ndarray  #: (N, 3) vertices of the convex hull: their projection bounds the mesh's
    #: Where a distractor mesh came from, as a sample's params record it (a BOP
    #: models folder's: ``{"bop_models": folder as the spec writes it, "obj_id": id}``); None otherwise.
    origin: dict | None = None

    @property
    def vertices(self) -> np.ndarray:
        return np.asarray(self.mesh.vertices, dtype=np.float64)

    @property
    def faces(self) -> np.ndarray:
        return np.asarray(self.mesh.faces, dtype=np.int64)


def hull_points(vertices: np.ndarray) -> np.ndarray:
    """The vertices of the convex hull of ``vertices`` (N, 3); all unique
    vertices when the hull is degenerate (a flat model)."""
    pts = np.unique(np.asarray(vertices, np.float64), axis=0)
    if len(pts) < 5:
        return pts
    try:
        return pts[ConvexHull(pts).vertices]
    except (QhullError, ValueError):
        return pts


def exact_diameter(vertices: np.ndarray) -> float:
    """Largest distance between two of ``vertices`` (N, 3); exact (the pair lies
    on the convex hull, searched exhaustively among the hull vertices that can
    still belong to it).

    A distance is found first (a, the farthest point from the centroid; b, the
    farthest from a). Around c, the midpoint of a and b, a point p at distance
    r_p from c is at most r_p + r_max from any other, so points with r_p + r_max
    below |a - b| cannot belong to the farthest pair and are left out; the rest
    are compared pair by pair with the same arithmetic as a full search, so the
    result is the same float."""
    pts = hull_points(vertices)
    if len(pts) < 2:
        return 0.0
    a = pts[int(np.argmax(((pts - pts.mean(axis=0)) ** 2).sum(-1)))]
    b = pts[int(np.argmax(((pts - a) ** 2).sum(-1)))]
    found = float(np.sqrt(((a - b) ** 2).sum()))
    r = np.sqrt(((pts - 0.5 * (a + b)) ** 2).sum(-1))
    keep = r + r.max() >= found * (1.0 - 1e-9) - 1e-12  # generous: rounding never drops a candidate
    cand = pts[keep]
    best = 0.0
    for start in range(0, len(cand), 1024):
        block = cand[start:start + 1024]
        d2 = ((block[:, None, :] - cand[None, :, :]) ** 2).sum(-1)
        best = max(best, float(d2.max()))
    return float(np.sqrt(best))


def _appearance_bytes(mesh) -> list[bytes]:
    visual = mesh.visual
    out = []
    if getattr(visual, "kind", None) == "texture":
        uv = getattr(visual, "uv", None)
        if uv is not None:
            out.append(np.ascontiguousarray(uv, dtype=np.float64).tobytes())
        image = getattr(getattr(visual, "material", None), "baseColorTexture", None)
        if image is None:
            image = getattr(getattr(visual, "material", None), "image", None)
        if image is not None:
            out.append(np.asarray(image).tobytes())
    elif getattr(visual, "kind", None) in ("vertex", "face"):
        out.append(np.ascontiguousarray(visual.vertex_colors).tobytes())
    return out


def load_mesh(path: str | Path, units: str):
    """The mesh at ``path`` as one ``trimesh.Trimesh`` in metres (visuals kept)."""
    path = Path(path)
    if units not in UNIT_SCALE:
        raise ModelError(path, f"expected units m, cm or mm, got {units!r}")
    if not path.is_file():
        raise ModelError(path, "mesh file not found")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for broken files
        raise ModelError(path, f"cannot load the mesh ({type(exc).__name__}: {exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(getattr(mesh, "faces", [])) == 0:
        raise ModelError(path, "the file has no triangle faces (a point cloud or an empty scene?)")
    if not np.all(np.isfinite(mesh.vertices)):
        raise ModelError(path, "the mesh has non-finite vertex coordinates")
    scale = UNIT_SCALE[units]
    if scale != 1.0:
        mesh.apply_scale(scale)
    return mesh


def load_model(path: str | Path, units: str, obj_id: int = 1, name: str | None = None,
               keypoint_count: int = 8, surface_samples: int = 20000, symmetric: bool = False) -> ObjectModel:
    """Load a mesh and compute its :class:`ModelInfo`. Deterministic; the costly
    parts (keypoints, hull, diameter) come from :mod:`pvnet_data.assets.model_cache`
    when this mesh was loaded with these settings before."""
    path = Path(path)
    mesh = load_mesh(path, units)
    vertices = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    h = hashlib.sha256()
    for blob in [vertices.tobytes(), faces.tobytes(), *_appearance_bytes(mesh)]:
        h.update(blob)
    digest = h.hexdigest()
    used = vertices[np.unique(faces)]
    lo, hi = used.min(axis=0), used.max(axis=0)
    center = 0.5 * (lo + hi)

    def compute() -> dict:
        try:
            keypoints = surface_keypoints(used, _reindex(faces), center, keypoint_count, surface_samples)
        except ValueError as exc:
            raise ModelError(path, str(exc)) from None
        hull = hull_points(used)
        return {"keypoints_3d": keypoints, "hull_vertices": hull, "diameter": np.float64(exact_diameter(hull))}

    # Keypoints, hull and diameter depend on the loaded mesh and the keypoint settings alone.
    costly = cached_arrays(("model", digest, int(keypoint_count), int(surface_samples)),
                           ("keypoints_3d", "hull_vertices", "diameter"), compute)
    info = ModelInfo(obj_id=obj_id, name=name or path.stem, diameter=float(costly["diameter"]),
                     bbox_min=lo, bbox_size=hi - lo, corners_3d=bbox_corners(lo, hi), center_3d=center,
                     keypoints_3d=np.asarray(costly["keypoints_3d"], np.float64), symmetric=symmetric)
    return ObjectModel(mesh=mesh, info=info, digest=digest, hull_vertices=np.asarray(costly["hull_vertices"]))


def _reindex(faces: np.ndarray) -> np.ndarray:
    """Faces renumbered onto ``vertices[np.unique(faces)]``."""
    _, inverse = np.unique(faces, return_inverse=True)
    return inverse.reshape(faces.shape)


def vertex_colors(mesh) -> np.ndarray:
    """(N, 4) uint8 RGBA per vertex of a mesh: its vertex colours, or its texture
    sampled at each vertex's UV; mid grey where it has no appearance."""
    visual = getattr(mesh, "visual", None)
    try:
        if getattr(visual, "kind", None) == "texture":
            visual = visual.to_color()
        if getattr(visual, "kind", None) in ("vertex", "face"):
            colors = np.asarray(visual.vertex_colors, np.uint8)
            if colors.shape == (len(mesh.vertices), 4):
                return colors
    except (ValueError, AttributeError, TypeError):  # a texture trimesh cannot sample
        pass
    return np.full((len(mesh.vertices), 4), (128, 128, 128, 255), np.uint8)


def model_ply_bytes(mesh, encoding: str = "binary", scale: float = 1.0) -> bytes:
    """A PLY of a mesh with vertex normals and colours (sampled from its texture
    where it has one, mid grey where it has no appearance), its vertices
    multiplied by ``scale``: the data set's copy of a model and the exports'."""
    vertices = np.asarray(mesh.vertices) if scale == 1.0 else np.asarray(mesh.vertices) * scale
    out = trimesh.Trimesh(vertices=vertices, faces=np.asarray(mesh.faces), vertex_colors=vertex_colors(mesh),
                          process=False)
    return trimesh.exchange.ply.export_ply(out, encoding=encoding, vertex_normal=True)


def write_ply(path: str | Path, mesh) -> None:
    """A binary PLY of a mesh (metres) with vertex normals and colours, as the
    data set's copy of a model."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(model_ply_bytes(mesh))


def model_from_dataset(info_json: dict, ply_path: str | Path) -> ObjectModel:
    """An object of an existing data set: its saved geometry (``models/*.ply``,
    metres) with the model info of its manifest, keypoints included (not
    recomputed, so that they stay exactly those of the data set)."""
    info = ModelInfo.from_json({k: v for k, v in info_json.items()
                                if k not in ("model_file", "model_path", "mesh", "units", "num_keypoints")})
    mesh = load_mesh(ply_path, "m")
    used = np.asarray(mesh.vertices, np.float64)[np.unique(mesh.faces)]
    h = hashlib.sha256(np.asarray(mesh.vertices).tobytes() + np.asarray(mesh.faces).tobytes())
    return ObjectModel(mesh=mesh, info=info, digest=h.hexdigest(), hull_vertices=hull_points(used))


def spec_models(spec) -> list[ObjectModel]:
    """The objects of a dataset spec, loaded with its keypoint settings."""
    return [load_model(spec.resolve(o.mesh), o.units, o.id, o.name, spec.keypoints.count,
                       spec.keypoints.surface_samples, o.symmetric) for o in spec.objects]


def scale_symmetries(discrete, continuous, scale: float) -> dict:
    """BOP's ``symmetries_discrete`` (4x4 transforms, 16 numbers row-major) and
    ``symmetries_continuous`` (``{"axis", "offset"}``) with their translations
    and offsets multiplied by ``scale`` (to change units); the keys whose list
    is empty are left out."""
    out = {}
    mats = []
    for m in discrete or []:
        T = np.asarray(m, np.float64).reshape(4, 4).copy()
        T[:3, 3] *= scale
        mats.append(T.ravel().tolist())
    if mats:
        out["symmetries_discrete"] = mats
    cont = [{"axis": [float(v) for v in _get(c, "axis")], "offset": [float(v) * scale for v in _get(c, "offset")]}
            for c in continuous or []]
    if cont:
        out["symmetries_continuous"] = cont
    return out


def _get(c, key):
    value = c.get(key, [0.0, 0.0, 0.0]) if isinstance(c, dict) else getattr(c, key)
    return list(value)


def spec_symmetries(obj) -> dict:
    """An object spec's symmetries as BOP's models_info.json writes them, but in
    metres (both keys, possibly empty, when the spec gives symmetries)."""
    if obj.symmetries is None:
        return {}
    return symmetries_in_metres(obj.symmetries.discrete, obj.symmetries.continuous, obj.units)


def symmetries_in_metres(discrete, continuous, units: str) -> dict:
    """Symmetries given in ``units`` (BOP's form, see :func:`scale_symmetries`)
    in metres, both keys present (possibly empty), as a manifest records them."""
    scaled = scale_symmetries(discrete, continuous, UNIT_SCALE[units])
    return {"symmetries_discrete": scaled.get("symmetries_discrete", []),
            "symmetries_continuous": scaled.get("symmetries_continuous", [])}


def mesh_files(folder: Path) -> list[Path]:
    """The mesh files under ``folder`` (searched recursively), in name order."""
    return sorted(p for p in Path(folder).rglob("*") if p.suffix.lower() in MESH_SUFFIXES and p.is_file())


def load_distractors(folder: Path, units: str, id_base: int) -> list[ObjectModel]:
    """The distractor meshes under ``folder``, ids from ``id_base`` on (they are
    never annotated: one keypoint, few surface samples)."""
    return [load_model(path, units, id_base + k, path.stem, keypoint_count=1, surface_samples=100)
            for k, path in enumerate(mesh_files(folder))]


def _bop_distractor_ids(folder: Path, ids) -> list[int]:
    """``ids`` of a BOP distractors section, or (None) every object of its folder."""
    return list(ids) if ids is not None else sorted(int(k) for k in read_models_info(folder))


def spec_distractors(spec, section, id_base: int) -> list[ObjectModel]:
    """The distractors of a spec's ``distractors`` section (composites' or
    scenes', :class:`~pvnet_data.spec.bop.DistractorSource`): the meshes under
    ``dir`` (:func:`load_distractors`), or the objects ``ids`` of the BOP
    models folder ``bop_models`` in millimetres, each with its vertex colours
    or the texture its PLY names, as :func:`load_model` reads any mesh, and its
    :attr:`ObjectModel.origin` (the folder as the spec writes it, the BOP id)
    for the params; ids from ``id_base`` on; none for neither."""
    if section.dir is not None:
        return load_distractors(spec.resolve(section.dir), section.units, id_base)
    if section.bop_models is None:
        return []
    folder = spec.resolve(section.bop_models)
    return [dataclasses.replace(load_model(folder / bop_model_file(i), "mm", id_base + k, f"obj_{i:06d}",
                                           keypoint_count=1, surface_samples=100),
                                origin={"bop_models": str(section.bop_models), "obj_id": i})
            for k, i in enumerate(_bop_distractor_ids(folder, section.ids))]


def distractors_digest(spec, section) -> str | None:
    """What identifies the files a ``distractors`` section reads (their paths
    and sizes, :func:`~pvnet_data.store.files.listing_digest`), for the spec
    hash: the meshes under ``dir``, or a BOP folder's models_info.json and the
    plys of ``ids`` with the textures they name; None for neither."""
    if section.dir is not None:
        folder = spec.resolve(section.dir)
        return listing_digest(hashlib.sha256(), folder, mesh_files(folder)).hexdigest()
    if section.bop_models is None:
        return None
    folder = spec.resolve(section.bop_models)
    files = [folder / "models_info.json"]
    for i in _bop_distractor_ids(folder, section.ids):
        ply = folder / bop_model_file(i)
        texture = ply_texture_name(ply)
        files += [ply] if texture is None else [ply, folder / texture]
    return listing_digest(hashlib.sha256(b"bop_models\n"), folder, files).hexdigest()
