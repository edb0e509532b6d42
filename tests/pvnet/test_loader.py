"""The trainer's loader (pvnet_data.pvnet.loader): each epoch's order a seeded
permutation shared out between processes, and the batches the data set's
crops in that order."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the loader is torch's (the train extra)")
pytestmark = pytest.mark.torch  # deselected by the newest-releases run (.ci/run)

from pvnet_data.pvnet.loader import EpochBatches, epoch_order  # noqa: E402
from pvnet_data.spec import AugmentSpec  # noqa: E402


def test_an_epochs_order_is_a_permutation_shared_out_between_processes():
    whole = epoch_order(23, seed=4, epoch=2)
    assert sorted(whole.tolist()) == list(range(23))
    assert not np.array_equal(whole, epoch_order(23, seed=4, epoch=3))  # each epoch its own order
    shares = [epoch_order(23, 4, 2, rank=r, world=3) for r in range(3)]
    assert sorted(np.concatenate(shares).tolist()) == list(range(23))  # disjoint and complete
    assert [len(s) for s in shares] == [8, 8, 7]
    np.testing.assert_array_equal(epoch_order(23, 4, 2, limit=5), whole[:5])


def test_epoch_batches_cover_the_order_in_batches():
    sampler = EpochBatches(10, batch_size=4, seed=1)
    sampler.set_epoch(3)
    batches = list(sampler)
    assert len(sampler) == len(batches) == 3 and [len(b) for b in batches] == [4, 4, 2]
    assert [i for b in batches for e, i in b] == epoch_order(10, 1, 3).tolist()
    assert all(e == 3 for b in batches for e, _ in b)
    assert len(EpochBatches(10, 4, 1, steps_per_epoch=2)) == 2


def test_loader_gives_the_datasets_crops_in_the_epochs_order(tiny_data):
    """The trainer's loader (batches filled in a persistent worker) gives, epoch
    after epoch, the unbatched data set's crops in the order of one DataLoader
    per epoch over a (seed, epoch) permutation, as before."""
    from pvnet_data import open_dataset
    from pvnet_data.pvnet.data import PVNetData, class_table
    from pvnet_data.pvnet.loader import make_loader
    from pvnet_data.pvnet.targets import batch_targets

    ds = open_dataset(tiny_data)
    classes = class_table([ds])
    data = PVNetData([ds], [(0, j) for j in range(len(ds))], classes, (64, 64), AugmentSpec(), seed=5)
    loader = make_loader(data, 3, 1, seed=5, steps_per_epoch=2)
    for epoch in (0, 1):
        loader.batch_sampler.set_epoch(epoch)
        old = np.random.default_rng([5, epoch]).permutation(len(data))[:2 * 3].tolist()  # as before
        data.epoch = epoch
        want = torch.utils.data.default_collate([data[i] for i in old])
        raw = list(loader)
        assert len(raw) == 2
        assert raw[0]["mask"].dtype == raw[0]["label"].dtype == torch.uint8 and "vertex" not in raw[0]  # compact
        got = [{**b, **batch_targets(b, "cpu")} for b in raw]  # the vectors are made where the batch goes
        for key in want:
            a = torch.cat([b[key] for b in got])
            assert a.dtype == want[key].dtype and a.shape == want[key].shape, key
            if key == "vertex":
                torch.testing.assert_close(a, want[key], atol=3e-7, rtol=0)
            else:
                torch.testing.assert_close(a, want[key], atol=0, rtol=0, equal_nan=True)
