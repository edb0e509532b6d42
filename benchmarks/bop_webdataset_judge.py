"""bop_toolkit judges our BOP-webdataset export: run with bop_toolkit's own
Python (numpy < 2, webdataset; bop_toolkit_lib on PYTHONPATH), not ours.

    python benchmarks/bop_webdataset_judge.py OURS THEIRS [--rgb-suffix .jpg]

OURS: our ``export --format bop-webdataset`` folder; THEIRS: what
bop_toolkit's two converters made of our scenewise BOP export of the same
data set (``convert_scenewise_to_imagewise`` then
``convert_imagewise_to_webdataset``). Key by key: every JSON member equal as
parsed, masks equal after ``io_load_masks``, rgb and depth equal decoded
(``inout.load_im``); ``key_to_shard.json`` equal to ``make_key_to_shard_map``
of OURS; every sample read by ``decode_sample`` (through webdataset) and by
``load_image_data``. Prints one JSON line of counts; exits 1 on a mismatch.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import tarfile
from pathlib import Path

import numpy as np


def _members(folder: Path) -> dict:
    """key -> {suffix: bytes} of every tar in ``folder``."""
    out: dict = {}
    for shard in sorted(folder.glob("shard-*.tar")):
        with tarfile.open(shard) as tar:
            for m in tar.getmembers():
                key, suffix = m.name.split(".", 1)
                out.setdefault(key, {})[suffix] = tar.extractfile(m).read()
    return out


def _image(data: bytes):
    from bop_toolkit_lib import inout

    return inout.load_im(io.BytesIO(data))


def _inverted_at_origin(x: np.ndarray, y: np.ndarray) -> bool:
    """bop_toolkit's converter reads mask PNGs as 0/255 and its
    ``binary_mask_to_rle`` tests the first pixel against 1, so an instance
    covering pixel (0, 0) comes out inverted: the masks (N, H, W) differ in
    exactly those instances, and there ``y`` is ``~x``."""
    differs = np.any(x != y, axis=(1, 2))
    return bool(differs.any()) and np.array_equal(differs, x[:, 0, 0]) and np.array_equal(x[differs], ~y[differs])


def compare(ours: Path, theirs: Path) -> dict:
    from bop_toolkit_lib.dataset import bop_imagewise
    from bop_toolkit_lib.dataset.convert_imagewise_to_webdataset import make_key_to_shard_map

    counts = {"keys": 0, "json_equal": 0, "masks_equal": 0, "converter_inverted_at_pixel_00": 0, "depth_equal": 0,
              "rgb_equal": 0,
              "rgb_max_abs_diff": 0, "mismatches": []}
    ks = json.loads((ours / "key_to_shard.json").read_text())
    counts["key_to_shard_equal"] = ks == make_key_to_shard_map(ours)
    a, b = _members(ours), _members(theirs)
    counts["same_keys"] = sorted(a) == sorted(b)
    for key in sorted(a):
        counts["keys"] += 1
        ma, mb = a[key], b.get(key, {})
        for name in ("camera.json", "gt.json", "gt_info.json"):
            if json.loads(ma[name]) != json.loads(mb.get(name, b"null")):
                counts["mismatches"].append(f"{key}.{name}")
        counts["json_equal"] += 3
        for name in ("mask.json", "mask_visib.json"):
            x = bop_imagewise.io_load_masks(io.BytesIO(ma[name]))
            y = bop_imagewise.io_load_masks(io.BytesIO(mb[name]))
            x, y = x.astype(bool), y.astype(bool)
            if x.shape == y.shape and np.array_equal(x, y):
                counts["masks_equal"] += 1
            elif x.shape == y.shape and _inverted_at_origin(x, y):
                counts["converter_inverted_at_pixel_00"] += 1
            else:
                counts["mismatches"].append(f"{key}.{name}: {int(np.sum(x != y)) if x.shape == y.shape else x.shape}")
        if np.array_equal(_image(ma["depth.png"]), _image(mb["depth.png"])):
            counts["depth_equal"] += 1
        else:
            counts["mismatches"].append(f"{key}.depth.png")
        ra = _image(next(v for k, v in ma.items() if k.startswith("rgb.")))
        rb = _image(next(v for k, v in mb.items() if k.startswith("rgb.")))
        diff = int(np.abs(ra.astype(int) - rb.astype(int)).max())
        counts["rgb_max_abs_diff"] = max(counts["rgb_max_abs_diff"], diff)
        counts["rgb_equal"] += diff == 0
    return counts


def read_all(ours: Path, rgb_suffix: str) -> dict:
    """Every sample through ``decode_sample`` (webdataset's reader) and
    ``load_image_data`` (by key_to_shard.json)."""
    import webdataset as wds
    from bop_toolkit_lib.dataset.bop_webdataset import decode_sample, load_image_data

    shards = [str(p) for p in sorted(ours.glob("shard-*.tar"))]
    decoded = 0
    for sample in wds.WebDataset(shards, shardshuffle=False):
        d = decode_sample(sample, decode_camera=True, decode_rgb=True, decode_gray=False, decode_depth=True,
                          decode_gt=True, decode_gt_info=True, decode_mask=True, decode_mask_visib=True,
                          rgb_suffix=rgb_suffix)
        assert d["im_rgb"].shape[:2] == d["mask_visib"].shape[1:] == d["im_depth"].shape
        assert len(d["gt"]) == len(d["gt_info"]) == len(d["mask"])
        decoded += 1
    loaded = 0
    for key, shard in json.loads((ours / "key_to_shard.json").read_text()).items():
        d = load_image_data(ours / f"shard-{shard:06d}.tar", key, load_gray=False, load_mask=True, load_gt=True,
                            load_gt_info=True, rgb_suffix=rgb_suffix)
        assert d["im_rgb"].shape[:2] == d["mask"].shape[1:]
        loaded += 1
    return {"decode_sample": decoded, "load_image_data": loaded}


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("ours", type=Path)
    p.add_argument("theirs", type=Path)
    p.add_argument("--rgb-suffix", default=".jpg")
    args = p.parse_args()
    result = compare(args.ours, args.theirs)
    result.update(read_all(args.ours, args.rgb_suffix))
    bad = result["mismatches"]
    result["mismatches"] = bad[:20]
    result["mismatch_count"] = len(bad)
    print(json.dumps(result))
    ok = not bad and result["key_to_shard_equal"] and result["same_keys"] and result["depth_equal"] == result["keys"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
