"""Decoding image files that pvnet-data did not write (imports, background
photos, ``predict``'s images), so that a damaged one is an error naming it.

libjpeg decodes a JPEG with damaged data to wrong pixels and says so only by
printing ``Corrupt JPEG data: ...`` on the process's standard error, with no
file name, where OpenCV does not catch it. :func:`decode_image_file` catches
what the decoder prints there while it runs and turns it into a
:class:`~pvnet_data.errors.DatasetError` naming the file; so does a file that
decodes to nothing. Anything else a decoder prints (libpng's notes) is logged
as a warning naming the file. Our own shards need none of this: a shard is checked
against its checksum before it is read (:class:`~pvnet_data.store.shards.ShardReader`).

The capture redirects file descriptor 2 for the duration of one decode, so it
is for processes that decode on one thread at a time (the command, and each
worker process), as pvnet-data's are.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from pvnet_data.errors import DatasetError

__all__ = ["DAMAGE", "decode_image_file", "read_image_file"]

log = logging.getLogger(__name__)

#: What libjpeg prints for data it decodes to wrong pixels.
DAMAGE = ("Corrupt JPEG data", "Premature end of JPEG file", "Bogus", "Invalid JPEG", "JPEG datastream contains")


def _decode_capturing_stderr(data: np.ndarray, flags: int) -> tuple[np.ndarray | None, str]:
    sys.stderr.flush()
    with tempfile.TemporaryFile() as sink:
        saved = os.dup(2)
        try:
            os.dup2(sink.fileno(), 2)
            image = cv2.imdecode(data, flags)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        sink.seek(0)
        said = sink.read().decode(errors="replace").strip()
    return image, said


def decode_image_file(data: np.ndarray, flags: int, path: str | Path) -> np.ndarray:
    """``cv2.imdecode(data, flags)`` of the bytes of the file at ``path``,
    raising a :class:`~pvnet_data.errors.DatasetError` that names the file
    when they do not decode, or decode with the decoder's complaint (a damaged
    JPEG: its pixels would be wrong)."""
    data = np.asarray(data, np.uint8).reshape(-1)
    if data.size == 0:
        raise DatasetError(path, "cannot read this image: the file is empty (expected a png or jpg)")
    image, said = _decode_capturing_stderr(data, flags)
    if image is None:
        why = f" ({' '.join(said.split())})" if said else ""
        raise DatasetError(path, f"cannot read this image: not png or jpg data, or damaged{why}")
    said = " ".join(said.split())
    if any(sign in said for sign in DAMAGE):
        raise DatasetError(path, f"this image is damaged: the decoder says {said!r}; its pixels would be wrong "
                                 "(fetch or export the file again)")
    if said:  # a note that does not touch the pixels (libpng's "iCCP: known incorrect sRGB profile")
        log.warning("%s: the image decoder says: %s", path, said)
    return image


def read_image_file(path: str | Path, flags: int) -> np.ndarray:
    """Read and decode the image file at ``path`` (:func:`decode_image_file`)."""
    try:
        data = np.fromfile(str(path), np.uint8)
    except FileNotFoundError:
        raise DatasetError(path, "cannot read this image: no such file") from None
    except OSError as exc:
        raise DatasetError(path, f"cannot read this image ({exc.strerror or exc})") from None
    return decode_image_file(data, flags, path)
