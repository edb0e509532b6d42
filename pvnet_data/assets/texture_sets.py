"""The room's textures (``scenes.room.textures_dir``): a folder of images, as
:class:`~pvnet_data.assets.backgrounds.Backgrounds` draws them, or a folder of
PBR material sets as cc_textures (ambientCG) ships them, one subfolder per
material::

    textures/Bricks051/Bricks051_2K_Color.jpg
                       Bricks051_2K_Roughness.jpg
                       Bricks051_2K_NormalGL.jpg   (or NormalDX, Normal)
                       Bricks051_2K_Metalness.jpg  (where the material has one)
                       Bricks051_2K_Displacement.jpg, ..._AmbientOcclusion.jpg (not used)

A map is named by the last ``_``-separated word of its file name, matched
without regard to case (:data:`MAP_WORDS`): base colour (``Color``,
``BaseColor``, ``Albedo``, ``Diffuse``), ``Roughness``, the normal map
(``NormalGL``, ``Normal``: OpenGL's convention, green up; ``NormalDX``:
DirectX's, its green channel flipped here to OpenGL's) and ``Metalness``
(``Metallic``); ``Displacement``, ``AmbientOcclusion`` and the like are known
and left out. A subfolder holding any such map is a material set, and a
folder holding one or more is read as sets (its loose images left out, with a
warning); else it is a folder of images, drawn exactly as before.

A scene draws one set (one integer from its generator) and its maps whole
(they tile seamlessly), each scaled to the room's texture size:
:class:`RoomTexture`, with the record of what was drawn (:meth:`RoomTexture.params`).
A set without a colour map, a map that is not a whole JPEG or PNG (or does
not decode when drawn), and a folder with neither images nor sets are
:class:`~pvnet_data.errors.SpecError` naming the spec file and the field.
"""

from __future__ import annotations

import hashlib
import logging
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from pvnet_data.assets.backgrounds import IMAGE_SUFFIXES, Backgrounds, image_problem
from pvnet_data.errors import DatasetError, SpecError
from pvnet_data.store.files import listing_digest
from pvnet_data.store.images import read_image_file

__all__ = ["MAP_WORDS", "UNUSED_MAP_WORDS", "MaterialSet", "RoomTexture", "TextureSets", "room_textures",
           "draw_room_texture", "map_word"]

log = logging.getLogger(__name__)

#: The maps a set's files are read as, by the last word of their names (lower
#: case), in the order one is preferred where a set has several of a kind:
#: ``(kind, convention)``; a normal map's convention is ``GL`` or ``DX``.
MAP_WORDS: dict[str, tuple[str, str]] = {
    "color": ("color", ""), "basecolor": ("color", ""), "albedo": ("color", ""), "diffuse": ("color", ""),
    "roughness": ("roughness", ""),
    "normalgl": ("normal", "GL"), "normal": ("normal", "GL"), "normaldx": ("normal", "DX"),
    "metalness": ("metallic", ""), "metallic": ("metallic", ""),
}
#: Maps cc_textures ships that no renderer here uses; they still make a subfolder a set.
UNUSED_MAP_WORDS = ("displacement", "height", "ambientocclusion", "ao", "opacity", "specular", "emission",
                    "idmask")
#: Decoded sets kept per process (each a few MiB at the room's texture size).
CACHE_SETS = 16
_COLOUR_WORDS = "_Color, _BaseColor, _Albedo or _Diffuse"


def map_word(path: Path) -> str:
    """The last ``_``-separated word of a file's name, lower case (``Bricks051_2K_NormalGL.jpg``: ``normalgl``)."""
    return path.stem.rsplit("_", 1)[-1].lower()


@dataclass(frozen=True)
class MaterialSet:
    """One material: its folder's ``name`` and its maps' files by kind
    (``color`` always; ``roughness``, ``normal``, ``metallic`` where found),
    the normal map's ``normal_convention`` (``GL`` or ``DX``)."""

    name: str
    maps: dict
    normal_convention: str = ""


@dataclass(frozen=True, eq=False)
class RoomTexture:
    """A room texture as drawn: ``color`` (px, px, 3) RGB uint8; where a
    material set has them, ``roughness`` and ``metallic`` (px, px) uint8
    (value / 255) and ``normal`` (px, px, 3) uint8 in OpenGL's convention
    (tangent space, green along +v); ``name`` and ``record`` (JSON: where it
    came from and how it was drawn)."""

    name: str
    color: np.ndarray
    roughness: np.ndarray | None = None
    normal: np.ndarray | None = None
    metallic: np.ndarray | None = None
    record: dict = field(default_factory=dict)

    def params(self) -> dict:
        """What a sample's params say of the room's texture: its name, and the record."""
        return {"name": self.name, **self.record}


def _read_set(d: Path, spec_file, field_name: str) -> MaterialSet | None:
    """The material set in folder ``d``, None when it holds no map; a set
    without a colour map, or with a map that is not whole, is a SpecError."""
    files = sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    found = [p for p in files if map_word(p) in MAP_WORDS or map_word(p) in UNUSED_MAP_WORDS]
    if not found:
        return None
    order = list(MAP_WORDS)
    maps, convention = {}, ""
    for p in sorted((p for p in found if map_word(p) in MAP_WORDS), key=lambda p: (order.index(map_word(p)), p.name)):
        kind, conv = MAP_WORDS[map_word(p)]
        if kind not in maps:
            maps[kind] = p
            convention = conv if kind == "normal" else convention
    if "color" not in maps:
        raise SpecError(spec_file, field_name, f"the material set {d.name}/ (under {d.parent}) has no base colour "
                        f"map: expected a jpg or png named *{_COLOUR_WORDS} beside its "
                        f"{', '.join(p.name for p in found)}")
    for kind, p in maps.items():
        why = image_problem(p)
        if why is not None:
            raise SpecError(spec_file, field_name, f"{d.name}/{p.name}, the {kind} map of the material set "
                            f"{d.name}, is {why}: expected a whole jpg or png")
    return MaterialSet(d.name, maps, convention)


class TextureSets:
    """A folder of PBR material sets (module docstring): ``sets`` by folder
    name; what a scene draws, :meth:`draw`."""

    def __init__(self, folder: Path, sets: list[MaterialSet], spec_file=None,
                 field_name: str = "scenes.room.textures_dir"):
        self.folder, self.sets, self.spec_file, self.field = Path(folder), sets, spec_file, field_name
        self._cache: OrderedDict[tuple, RoomTexture] = OrderedDict()

    def files(self) -> list[Path]:
        """Every map file the sets use, sorted."""
        return sorted(p for s in self.sets for p in s.maps.values())

    def digest(self) -> str:
        """Identifies the sets (their maps' relative names and sizes) for the spec hash."""
        return listing_digest(hashlib.sha256(b"pbr-sets-v1\n"), self.folder, self.files()).hexdigest()

    def _read(self, s: MaterialSet, kind: str, px: int) -> np.ndarray:
        path = s.maps[kind]
        flags = cv2.IMREAD_GRAYSCALE if kind in ("roughness", "metallic") else cv2.IMREAD_COLOR
        try:
            image = read_image_file(path, flags)
        except DatasetError as exc:
            raise SpecError(self.spec_file, self.field, f"{s.name}/{path.name}, the {kind} map of the material "
                            f"set {s.name}, does not decode ({exc.message}): expected a whole jpg or png") from None
        image = cv2.resize(image, (px, px), interpolation=cv2.INTER_AREA if min(image.shape[:2]) >= px
                           else cv2.INTER_LINEAR)
        if image.ndim == 3:
            image = np.ascontiguousarray(image[..., ::-1])  # RGB
        if kind == "normal" and s.normal_convention == "DX":
            image[..., 1] = 255 - image[..., 1]  # DirectX's green points down: OpenGL's up
        return image

    def draw(self, rng: np.random.Generator, px: int) -> RoomTexture:
        """A set drawn from ``rng`` (one integer), its maps scaled to ``px`` x ``px``."""
        s = self.sets[int(rng.integers(len(self.sets)))]
        got = self._cache.get((s.name, px))
        if got is not None:
            self._cache.move_to_end((s.name, px))
            return got
        maps = {kind: self._read(s, kind, px) for kind in s.maps}
        record = {"kind": "pbr", "maps": {kind: p.relative_to(self.folder).as_posix() for kind, p in s.maps.items()}}
        if "normal" in s.maps:
            record["normal_convention"] = s.normal_convention
        got = RoomTexture(s.name, maps["color"], maps.get("roughness"), maps.get("normal"), maps.get("metallic"),
                          record)
        self._cache[(s.name, px)] = got
        while len(self._cache) > CACHE_SETS:
            self._cache.popitem(last=False)
        return got


def room_textures(folder: Path, spec_file=None, field_name: str = "scenes.room.textures_dir"):
    """The textures under ``folder``: :class:`TextureSets` where it holds
    material sets, else :class:`~pvnet_data.assets.backgrounds.Backgrounds` of
    its images; a folder with neither is a SpecError naming ``field_name``."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SpecError(spec_file, field_name, f"expected a folder of jpg or png images or of PBR material sets, "
                        f"got {folder} (no such folder)")
    sets = [s for d in sorted(p for p in folder.iterdir() if p.is_dir())
            if (s := _read_set(d, spec_file, field_name)) is not None]
    if sets:
        in_sets = {p.parent for s in sets for p in s.maps.values()}
        loose = [p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and p.parent not in in_sets]
        if loose:
            log.warning("%s: %d image file(s) outside the %d material sets are left out (e.g. %s)", folder,
                        len(loose), len(sets), loose[0].relative_to(folder))
        return TextureSets(folder, sets, spec_file, field_name)
    if not any(p.suffix.lower() in IMAGE_SUFFIXES and p.is_file() for p in folder.rglob("*")):
        raise SpecError(spec_file, field_name, f"expected jpg or png images, or PBR material sets (a subfolder "
                        f"each, with a *_Color.jpg and optionally *_Roughness, *_NormalGL, *_Metalness), under "
                        f"{folder}, found neither (set {field_name}: null for built-in procedural ones)")
    return Backgrounds(folder, spec_file, field_name)


def draw_room_texture(textures, rng: np.random.Generator, px: int) -> RoomTexture:
    """The room's texture drawn from ``textures`` (:class:`TextureSets` or
    :class:`~pvnet_data.assets.backgrounds.Backgrounds`) with ``rng``: a
    Backgrounds draws as it always has (a random crop of a random image, or a
    procedural one), its crop recorded."""
    if isinstance(textures, TextureSets):
        return textures.draw(rng, px)
    image, name, how = textures.draw(rng, px, px)
    record = {"kind": "procedural"} if name == "procedural" else {"kind": "image", **({"crop": how} if how else {})}
    return RoomTexture(name, np.ascontiguousarray(image), record=record)
