"""What the format tests share, made once per session (tests read them and
write elsewhere): a data set of renders of the symmetric demo object and one of
composites, with their BOP exports (test_bop_export.py, test_bop.py, test_linemod.py,
test_real.py); composites of cut instances, each with its own K (test_coco.py,
test_yolo.py); one of renders and composites with JPEG colour, its
BOP-webdataset export and its scenewise BOP export (test_bop_webdataset.py,
test_bop_webdataset_import.py); and LINEMOD written as clean-pvnet ships it."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import trimesh

from conftest import DEMO_MESH, composite_changes

#: Renders of the demo object, with a discrete symmetry (a half turn about z).
RENDERS = {"renders": {"count": 5, "viewpoints": {"distance_m": [0.3, 0.5], "center_jitter_px": 30}},
           "objects.0.symmetries": {"discrete": [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]}}
WDS_SOURCE = {**composite_changes(count=5), "renders.count": 4, "output.image_format": "jpg"}


def read_json(path):
    return json.loads(path.read_text())


def read_mask(path):
    """A BOP or LINEMOD mask image as a boolean array."""
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED) > 0


@pytest.fixture(scope="session")
def wds_source(make_dataset):
    return make_dataset("wds", **WDS_SOURCE)


@pytest.fixture(scope="session")
def wds_export(wds_source, tmp_path_factory):
    from pvnet_data.formats.bop_webdataset import export_bop_webdataset
    from pvnet_data.renderers import RendererFactory

    return export_bop_webdataset(wds_source, tmp_path_factory.mktemp("wds") / "w", RendererFactory("osmesa", 1),
                                 maxcount=4, seed=3, progress=False)


@pytest.fixture(scope="session")
def wds_bop_export(wds_source, tmp_path_factory):
    from pvnet_data import export_bop
    from pvnet_data.renderers import RendererFactory

    return export_bop(wds_source, tmp_path_factory.mktemp("bop") / "b", RendererFactory("osmesa", 1), progress=False)


@pytest.fixture(scope="session")
def renders(make_dataset):
    return make_dataset("io", **RENDERS)


@pytest.fixture(scope="session")
def composites(make_dataset):
    return make_dataset("comp", **composite_changes()) / "composites"


@pytest.fixture(scope="session")
def mesh():
    from pvnet_data.assets.models import load_model

    return load_model(DEMO_MESH, "m").mesh


@pytest.fixture(scope="session")
def bop_renders(renders, tmp_path_factory):
    from pvnet_data import export_bop
    from pvnet_data.renderers import RendererFactory

    return export_bop(renders, tmp_path_factory.mktemp("bop") / "r", RendererFactory("osmesa", 1), split="test",
                      progress=False)


@pytest.fixture(scope="session")
def bop_composites(composites, tmp_path_factory):
    from pvnet_data import export_bop
    from pvnet_data.renderers import RendererFactory

    return export_bop(composites, tmp_path_factory.mktemp("bop") / "c", RendererFactory("osmesa", 1), progress=False)


@pytest.fixture(scope="session")
def cut_composites(make_dataset):
    """Composites of instances cut from renders, scaled: each with its own K
    (test_coco.py and test_yolo.py export them as they are)."""
    source = make_dataset("cutsrc", **{"renders.count": 6}) / "renders"
    return make_dataset("cut", **composite_changes(source=str(source), count=6, source_min_visib_fract=0.5,
                                                   occlusion="random")) / "composites"


def _write_linemod(root, cls="cat", n=4):
    """LINEMOD as clean-pvnet ships it, from its description."""
    from pvnet_data.assets.models import load_model
    from pvnet_data.formats.linemod import LINEMOD_K
    from pvnet_data.generation.sampling import pose_from_view
    from pvnet_data.renderers import create_renderer

    d = root / cls
    for sub in ("JPEGImages", "mask", "pose"):
        (d / sub).mkdir(parents=True)
    model = load_model(DEMO_MESH, "m", 6, cls)
    trimesh.Trimesh(model.vertices, model.faces, process=False).export(d / f"{cls}.ply")
    r = create_renderer("osmesa", 1)
    r.add_object(6, model.mesh)
    rng = np.random.default_rng(0)
    poses = []
    for i in range(n):
        v = rng.normal(size=3)
        R, t = pose_from_view(v / np.linalg.norm(v), rng.uniform(-90, 90), 0.5, model.info.center_3d, LINEMOD_K)
        out = r.render(6, R, t, LINEMOD_K, 640, 480, None)
        rgb = np.full((480, 640, 3), 90, np.uint8)
        rgb[out.mask] = 200
        cv2.imwrite(str(d / "JPEGImages" / f"{i:06d}.jpg"), rgb)
        cv2.imwrite(str(d / "mask" / f"{i:04d}.png"), out.mask.astype(np.uint8) * 255)
        np.save(d / "pose" / f"pose{i}.npy", np.concatenate([R, t[:, None]], 1))
        poses.append((R, t, out.mask))
    (d / "train.txt").write_text("".join(f"data/linemod/{cls}/JPEGImages/{i:06d}.jpg\n" for i in range(0, n, 2)))
    (d / "test.txt").write_text("".join(f"{i}\n" for i in range(1, n, 2)))
    r.close()
    return poses


@pytest.fixture
def write_linemod():
    """write_linemod(root, cls="cat", n=4) -> [(R, t, mask)] of the n images written."""
    return _write_linemod
