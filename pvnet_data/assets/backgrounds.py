"""Background photos: a SUN397-style folder (any tree of jpg/png), or built-in
procedural backgrounds when the spec gives none."""

from __future__ import annotations

import hashlib
import logging
from collections import OrderedDict
from pathlib import Path

import cv2
import numpy as np

from pvnet_data.assets.synthetic import procedural_background
from pvnet_data.errors import DatasetError, SpecError
from pvnet_data.store.files import listing_digest
from pvnet_data.store.images import read_image_file

__all__ = ["IMAGE_SUFFIXES", "CACHE_BYTES", "Backgrounds", "image_problem", "spec_backgrounds"]

log = logging.getLogger(__name__)
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
#: How many bytes of decoded photos each :class:`Backgrounds` keeps (per process).
CACHE_BYTES = 128 << 20


_SIGNATURES = (b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n")  # JPEG, PNG
#: How far from its end a whole file's last marker may lie (JPEG: the end-of-image
#: marker, PNG: the IEND chunk; some cameras append a few bytes after it).
_TAIL_BYTES = 4096


def image_problem(path: Path) -> str | None:
    """Why the file is not a whole JPEG or PNG, from its first and last bytes
    (None: it looks whole). A file cut short (a copy that stopped, a download
    that failed) keeps a valid header but lacks its last marker, and decodes to
    an error or to half a picture: caught here, before any worker draws it."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
            size = f.seek(0, 2)
            f.seek(max(0, size - _TAIL_BYTES))
            tail = f.read()
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    if head.startswith(_SIGNATURES[0]):
        return None if b"\xff\xd9" in tail else "a JPEG cut short (no end-of-image marker)"
    if head.startswith(_SIGNATURES[1]):
        return None if b"IEND" in tail[-64:] else "a PNG cut short (no IEND chunk)"
    return "not JPEG or PNG data"


class Backgrounds:
    """Draws backgrounds of a given size; ``files`` empty means procedural ones.

    Files under ``folder`` that are not whole JPEG or PNG files by their first
    and last bytes are left out (``unreadable``, with the reason; the caller
    warns once), the same in every process, so that draws stay reproducible; a
    folder with no readable photo is a :class:`~pvnet_data.errors.SpecError`
    naming ``spec_file``. A photo that still fails to decode when drawn is
    drawn again, from the same generator (every process fails on the same file,
    so the samples stay the same whatever the workers)."""

    def __init__(self, folder: Path | None, spec_file: Path | None = None, field: str = "backgrounds.dir"):
        self.folder = folder
        self.files: list[Path] = []
        self.unreadable: list[tuple[Path, str]] = []  # (file, why)
        if folder is not None:
            found = sorted(p for p in Path(folder).rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
            why = [image_problem(p) for p in found]
            self.files = [p for p, w in zip(found, why) if w is None]
            self.unreadable = [(p, w) for p, w in zip(found, why) if w is not None]
            what = "photo" if field == "backgrounds.dir" else "image"
            if not found:
                raise SpecError(spec_file, field, f"expected jpg or png {what}s under {folder}, found none "
                                f"(set {field}: null for built-in procedural ones)")
            if not self.files:
                raise SpecError(spec_file, field, f"none of the {len(found)} {what} file(s) under {folder} "
                                f"is a readable jpg or png (e.g. {found[0].name}: {self.unreadable[0][1]})")
        self._failed: set[Path] = set()  # files that looked whole but did not decode, in this process
        self._cache: OrderedDict[Path, np.ndarray] = OrderedDict()  # decoded photos, least recently used first
        self._cached_bytes = 0

    def _photo(self, path: Path) -> np.ndarray:
        """The photo at ``path``, decoded (BGR): once per process while it stays
        among the last :data:`CACHE_BYTES` of photos used (a folder of a few
        hundred photos is decoded once per worker; SUN397's 100k are not kept).
        The array is shared: callers resize it into a new one, never write it."""
        image = self._cache.get(path)
        if image is not None:
            self._cache.move_to_end(path)
            return image
        image = read_image_file(path, cv2.IMREAD_COLOR)
        self._cache[path] = image
        self._cached_bytes += image.nbytes
        while self._cached_bytes > CACHE_BYTES and len(self._cache) > 1:
            _, old = self._cache.popitem(last=False)
            self._cached_bytes -= old.nbytes
        return image

    def warn_unreadable(self) -> None:
        """Log, once, the files left out for not being whole JPEG or PNG files."""
        if self.unreadable:
            names = "; ".join(f"{p.relative_to(self.folder)}: {why}" for p, why in self.unreadable[:3])
            more = f"; and {len(self.unreadable) - 3} more" if len(self.unreadable) > 3 else ""
            total = len(self.unreadable) + len(self.files)
            log.warning("%s: %d of %d image files are left out, drawing from the other %d: %s%s", self.folder,
                        len(self.unreadable), total, len(self.files), names, more)

    def digest(self) -> str:
        """Identifies the photo collection (relative names and sizes) for the spec hash."""
        if not self.files:
            return "procedural-v1"
        return listing_digest(hashlib.sha256(), self.folder, self.files).hexdigest()

    def sample(self, rng: np.random.Generator, width: int, height: int) -> tuple[np.ndarray, str]:
        """An RGB (height, width, 3) uint8 background and its name ('procedural' or
        the photo's path relative to the folder): a random crop of a random
        photo, scaled so that the crop keeps the photo's aspect ratio. The
        array is an RGB view (``[..., ::-1]``) of a C-contiguous BGR buffer, so
        that OpenCV encodes the finished image without a reordering copy."""
        image, name, _ = self.draw(rng, width, height)
        return image, name

    def draw(self, rng: np.random.Generator, width: int, height: int) -> tuple[np.ndarray, str, dict]:
        """:meth:`sample`'s background and name, and how it was drawn (the same
        draws): a photo's ``scale`` (from the photo to the scaled image),
        ``x0``, ``y0`` (the crop's corner in the scaled image) and ``of`` (the
        photo's width and height); empty for a procedural one."""
        if not self.files:
            return procedural_background(rng, width, height), "procedural", {}
        path, image = self._draw(rng)
        h, w = image.shape[:2]
        scale = max(width / w, height / h) * rng.uniform(1.0, 1.5)
        new_w, new_h = max(width, int(np.ceil(w * scale))), max(height, int(np.ceil(h * scale)))
        interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
        image = cv2.resize(image, (new_w, new_h), interpolation=interp)  # BGR: resizing works per channel
        x0 = int(rng.integers(0, new_w - width + 1))
        y0 = int(rng.integers(0, new_h - height + 1))
        crop = np.ascontiguousarray(image[y0:y0 + height, x0:x0 + width])
        how = {"scale": float(scale), "x0": x0, "y0": y0, "of": [int(w), int(h)]}
        return crop[..., ::-1], str(path.relative_to(self.folder)), how

    def _draw(self, rng: np.random.Generator) -> tuple[Path, np.ndarray]:
        """A random photo that decodes (at least 2x2 pixels), drawn again from
        ``rng`` past any that does not (warned once per process)."""
        while True:
            path = self.files[int(rng.integers(len(self.files)))]
            if path in self._failed:
                continue
            try:
                image = self._photo(path)
            except DatasetError as exc:
                image, why = None, exc.message
            else:
                why = "smaller than 2x2 pixels"
            if image is not None and image.shape[0] >= 2 and image.shape[1] >= 2:
                return path, image
            self._failed.add(path)
            if len(self._failed) == len(self.files):
                raise DatasetError(self.folder, f"none of its {len(self.files)} image files decodes (the last, "
                                                f"{path.name}: {why})")
            log.warning("%s: %s; it is left out and another image drawn", path, why)


def spec_backgrounds(spec) -> Backgrounds:
    """The backgrounds a spec asks for (``backgrounds.dir``, or procedural ones)."""
    folder = spec.resolve(spec.backgrounds.dir) if spec.backgrounds.dir is not None else None
    return Backgrounds(folder, spec.source)
