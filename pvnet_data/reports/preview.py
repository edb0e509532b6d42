"""Pictures of a data set: a contact sheet with each instance's visible mask
outline, its keypoints and its 3D bounding box projected from the pose."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from pvnet_data.errors import DatasetError, PvnetDataError
from pvnet_data.geometry import BBOX_EDGES, bop_bbox_extent, project_points
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.files import atomic_path
from pvnet_data.store.outputs import claim_output_file

__all__ = ["PALETTE", "draw_sample", "zoom_window", "contact_sheet", "PREVIEW_SOFTWARE", "is_preview", "write_preview"]

#: Per-instance colours (RGB), cycled.
PALETTE = [(255, 64, 64), (64, 160, 255), (255, 200, 0), (200, 64, 255), (0, 220, 160), (255, 128, 0)]


def draw_sample(sample: dict, objects: dict, box_color=(0, 255, 0)) -> np.ndarray:
    """The sample's RGB image with, per instance, its visible mask tinted and
    outlined, the 3D box of (R, t, K) in ``box_color`` and the keypoints:
    filled where visible, a ring where hidden, the centre as a white ring."""
    img = sample["rgb"].copy()
    mask = sample["mask"]
    for i, inst in enumerate(sample["instances"]):
        color = PALETTE[i % len(PALETTE)]
        visible = (mask == i + 1).astype(np.uint8)
        tint = img.astype(np.float32)
        tint[visible > 0] = 0.7 * tint[visible > 0] + 0.3 * np.array(color, np.float32)
        img = tint.astype(np.uint8)
        contours, _ = cv2.findContours(visible, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, contours, -1, color, 1, cv2.LINE_AA)
        info = objects.get(inst["obj_id"])
        if info is not None:
            corners = project_points(info["corners_3d"], inst["K"], inst["R"], inst["t"])
            for a, b in BBOX_EDGES:
                pa, pb = corners[a], corners[b]
                if np.all(np.isfinite([pa, pb])) and np.abs(np.concatenate([pa, pb])).max() < 1e5:
                    cv2.line(img, _pt(pa), _pt(pb), box_color, 1, cv2.LINE_AA, shift=4)
        kps = inst["keypoints_2d"]
        seen = inst.get("keypoints_visible")
        for j, (u, v) in enumerate(kps):
            if not (np.isfinite(u) and np.isfinite(v)) or abs(u) > 1e5 or abs(v) > 1e5:
                continue
            if j == len(kps) - 1:
                cv2.circle(img, _pt((u, v)), 4 * 16, (255, 255, 255), 1, cv2.LINE_AA, shift=4)
            elif seen is None or seen[j]:  # visible: filled
                cv2.circle(img, _pt((u, v)), 3 * 16, color, -1, cv2.LINE_AA, shift=4)
                cv2.circle(img, _pt((u, v)), 3 * 16, (0, 0, 0), 1, cv2.LINE_AA, shift=4)
            else:  # hidden by the object itself or by another instance: a ring
                cv2.circle(img, _pt((u, v)), 3 * 16, color, 1, cv2.LINE_AA, shift=4)
    return img


def zoom_window(sample: dict, margin: float = 0.4, minimum: int = 96) -> tuple[int, int, int, int]:
    """A window (x0, y0, x1, y1) around the sample's instances (their visible
    boxes, grown by ``margin``), inside the image, with the image's aspect ratio."""
    H, W = sample["mask"].shape
    boxes = [bop_bbox_extent(i["bbox_visib"]) for i in sample["instances"] if i["bbox_visib"][2] >= 0]
    if not boxes:
        return 0, 0, W, H
    b = np.array(boxes)
    x0, y0 = b[:, 0].min(), b[:, 1].min()
    x1, y1 = (b[:, 0] + b[:, 2]).max(), (b[:, 1] + b[:, 3]).max()
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    w = max((x1 - x0) * (1 + 2 * margin), (y1 - y0) * (1 + 2 * margin) * W / H, minimum)
    w = min(w, W)
    h = w * H / W
    x0 = int(round(min(max(cx - w / 2, 0), W - w)))
    y0 = int(round(min(max(cy - h / 2, 0), H - h)))
    return x0, y0, x0 + int(round(w)), y0 + int(round(h))


def _pt(p) -> tuple[int, int]:
    """OpenCV drawing point with 4 fractional bits; pixel centres at integers."""
    return int(round(p[0] * 16)), int(round(p[1] * 16))


def contact_sheet(tiles: list[np.ndarray], labels: list[str], columns: int, tile_width: int = 320) -> np.ndarray:
    rows = -(-len(tiles) // columns)
    tile_height = max(int(round(t.shape[0] * tile_width / t.shape[1])) for t in tiles)
    sheet = np.full((rows * (tile_height + 4) + 4, columns * (tile_width + 4) + 4, 3), 32, np.uint8)
    for n, (tile, label) in enumerate(zip(tiles, labels)):
        h = int(round(tile.shape[0] * tile_width / tile.shape[1]))
        small = cv2.resize(tile, (tile_width, h), interpolation=cv2.INTER_AREA)
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
        small[:th + 8, :tw + 8] = (0.4 * small[:th + 8, :tw + 8]).astype(np.uint8)
        cv2.putText(small, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        r, c = divmod(n, columns)
        y, x = 4 + r * (tile_height + 4), 4 + c * (tile_width + 4)
        sheet[y:y + h, x:x + tile_width] = small
    return sheet


#: The PNG text chunk that marks a preview as ours: only such a file is replaced.
PREVIEW_SOFTWARE = "pvnet-data preview"


def is_preview(path: str | Path) -> bool:
    """Whether the file at ``path`` is a preview pvnet-data wrote (its PNG text chunk)."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            return getattr(im, "text", {}).get("Software") == PREVIEW_SOFTWARE
    except (OSError, ValueError):
        return False


def write_preview(dataset_path, out: str | Path, count: int = 16, columns: int = 4, seed: int = 0,
                  zoom: bool = False, overwrite: bool = False) -> Path:
    """Draw ``count`` samples (chosen at random with ``seed``) into a PNG contact
    sheet; with ``zoom`` each tile is cut to the window around its instances. An
    earlier preview at ``out`` is replaced only with ``overwrite``, any other file
    never, nor a path inside the data set."""
    from PIL import Image, PngImagePlugin

    if count < 1 or columns < 1:
        raise PvnetDataError(f"expected count and columns of at least 1, got count={count}, columns={columns}")
    ds = open_dataset(dataset_path)
    claim_output_file(out, (".png",), is_preview, (ds.root,), overwrite, what="preview")
    if len(ds) == 0:
        raise DatasetError(dataset_path, "has no samples to preview")
    rng = np.random.default_rng(seed)
    picks = np.sort(rng.choice(len(ds), size=min(count, len(ds)), replace=False))
    tiles, labels = [], []
    for i in picks:
        s = ds[int(i)]
        tile = draw_sample(s, ds.objects)
        if zoom:
            x0, y0, x1, y1 = zoom_window(s)
            tile = tile[y0:y1, x0:x1]
        tiles.append(tile)
        vis = ", ".join(f"{x['visib_fract']:.2f}" for x in s["instances"])
        labels.append(f"{s['id']} {s['kind']} visib {vis}")
    sheet = contact_sheet(tiles, labels, max(1, min(columns, len(tiles))))
    out = Path(out)
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", PREVIEW_SOFTWARE)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(out) as tmp:
            Image.fromarray(sheet).save(tmp, format="PNG", pnginfo=info)
    except OSError as exc:
        raise PvnetDataError(f"{out}: cannot write the preview image ({exc})") from None
    return out
