"""Oracle networks for the predict and evaluate tests: PVNet's outputs made
from a sample's ground truth (perfect segmentation and vectors), so that
voting and PnP alone decide the poses. Imports torch: only for tests that
need it."""

from __future__ import annotations

import numpy as np
import torch

from pvnet_data.pvnet.model import normalize
from pvnet_data.pvnet.targets import vector_targets


class Oracle(torch.nn.Module):
    """Returns the ground truth of one sample as PVNet's outputs."""

    def __init__(self, sample, classes):
        super().__init__()
        H, W = sample["mask"].shape
        C, K = classes.num_classes, classes.num_keypoints
        self.seg = torch.zeros(1, C + 1, H, W)
        self.vertex = torch.zeros(1, C, K, 2, H, W)
        labels = np.zeros((H, W), np.int64)
        for i, inst in enumerate(sample["instances"]):
            c = classes.index(inst["obj_id"])
            m = sample["mask"] == i + 1
            labels[m] = c + 1
            v = vector_targets((sample["mask"] == i + 1).astype(np.uint16), [inst["keypoints_2d"]])
            self.vertex[0, c] += torch.from_numpy(v)
        self.seg.scatter_(1, torch.from_numpy(labels)[None, None], 10.0)

    def forward(self, image):
        return self.seg, self.vertex


class BatchOracle(torch.nn.Module):
    """:class:`Oracle` for a batch: each input image gets the outputs of the
    sample whose image it is; counts its forward passes."""

    def __init__(self, samples, classes):
        super().__init__()
        self.known = [(normalize(torch.from_numpy(s["rgb"])[None]), Oracle(s, classes)) for s in samples]
        self.calls = 0

    def forward(self, image):
        self.calls += 1
        outs = [next(o for x, o in self.known if torch.equal(x[0], row)) for row in image]
        return torch.cat([o.seg for o in outs]), torch.cat([o.vertex for o in outs])
