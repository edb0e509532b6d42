"""A part with no renderer, for the job engine's tests on a bare install.

Sample ``i`` is a disc of a known pose's projection drawn with numpy: a box
model seen from its own seed (``sample_rng``), the disc at the projected
centre, mask and depth placed around it, annotated and flagged as a real
part's samples are. ``crash_at`` makes sample ``i`` raise (an error a part can
meet), ``die_at`` kills its worker process once (a marker file says it did).
"""

from __future__ import annotations

import os
import signal
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from pvnet_data.assets.models import load_model
from pvnet_data.generation.annotations import add_keypoint_flags, instance_annotation
from pvnet_data.generation.jobs import Job, PartPlan
from pvnet_data.generation.sampling import sample_rng
from pvnet_data.placed import Placed
from pvnet_data.store.sample import Sample

K = np.array([[100.0, 0.0, 40.0], [0.0, 100.0, 30.0], [0.0, 0.0, 1.0]])
W, H = 80, 60


@dataclass(frozen=True)
class FakeSettings:
    """The job's payload: where the mesh is, how many samples, what goes wrong."""

    mesh: str
    total: int = 10
    shard_size: int = 4
    seed: int = 3
    crash_at: int | None = None
    die_at: int | None = None
    died_marker: str | None = None
    skip_below: int = 0  #: samples below this index are skipped (make_sample gives None), as a scene view can be


def fake_model(settings: FakeSettings):
    return load_model(settings.mesh, "m", 1, "box", keypoint_count=4, surface_samples=500)


class FakeContext:
    def __init__(self, settings: FakeSettings, renderer_factory):
        self.settings = settings
        self.model = fake_model(settings)

    def make_sample(self, index: int) -> Sample:
        st = self.settings
        if index == st.crash_at:
            raise RuntimeError("the fake part fails here")
        if index < st.skip_below:
            return None
        if index == st.die_at and st.died_marker and not Path(st.died_marker).exists():
            Path(st.died_marker).write_text("died once")
            os.kill(os.getpid(), signal.SIGKILL)
        rng = sample_rng(st.seed, "renders", index)
        t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.5, 0.8)])
        R = np.eye(3)
        u, v = (K @ t / t[2])[:2]
        r = 8
        ys, xs = np.mgrid[0:2 * r + 1, 0:2 * r + 1]
        disc = (xs - r) ** 2 + (ys - r) ** 2 <= r * r
        x0, y0 = int(round(u)) - r, int(round(v)) - r
        mask = Placed(disc.astype(np.uint16), x0, y0, (H, W)).inside(W, H)
        depth = Placed(np.where(disc, np.float32(t[2]), np.float32(0)), x0, y0, (H, W)).inside(W, H)
        rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
        visible = mask.crop > 0
        inst = instance_annotation(1, R, t, K, self.model.info.keypoints_3d, visible, int(disc.sum()),
                                   Placed(disc, x0, y0).bbox(), offset=(mask.x, mask.y))
        sample = Sample(index, "render", rgb, K.copy(), mask, depth, [inst], {"t": t.tolist()})
        return add_keypoint_flags(sample, {1: self.model.info.keypoints_3d})


def fake_context(settings, renderer_factory):
    return FakeContext(settings, renderer_factory)


def fake_job(settings: FakeSettings, root: Path) -> Job:
    plan = PartPlan("renders", "render", settings.total, settings.shard_size, fake_context, {"fake": True},
                    exact_counts=not settings.skip_below, max_skipped=0.5 if settings.skip_below else None,
                    skip_hint="check the fake part")
    return Job(root=Path(root), digest=f"fake{settings.seed:04d}{settings.total:04d}{settings.skip_below:04d}",
               name="fake", provenance={},
               objects=[(fake_model(settings), {"num_keypoints": 4})], plans=[plan], image_format="png")


def box_mesh(folder: Path) -> str:
    path = Path(folder) / "box.ply"
    trimesh.creation.box(extents=[0.04, 0.03, 0.02]).export(path)
    return str(path)
