"""The training loop (pvnet_data.pvnet.trainer): the loss normalized per
image, a few steps that lower it, and the GPU paths run on a CPU. (Targets,
augmentation, symmetry, the model, checkpoints, the loader and runs have their
own files: test_targets.py, test_augment.py, ...)"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the trainer needs torch (the train extra)")
pytestmark = pytest.mark.torch  # deselected by the newest-releases run (.ci/run)

from pvnet_data.pvnet.model import PVNet, normalize  # noqa: E402
from pvnet_data.pvnet.trainer import pvnet_loss  # noqa: E402
from pvnet_data.spec import TrainSpec  # noqa: E402


def test_loss_is_normalized_per_image():
    B, C, K, H, W = 2, 1, 3, 8, 8
    label = torch.zeros(B, H, W, dtype=torch.long)
    label[0, :2, :2] = 1  # 4 pixels
    label[1, :4, :4] = 1  # 16 pixels
    target = torch.zeros(B, K, 2, H, W)
    vertex = torch.zeros(B, C, K, 2, H, W)
    vertex[:, 0, :, 0] = 0.5  # every object pixel off by 0.5 in x: smooth L1 = 0.125
    seg = torch.zeros(B, C + 1, H, W)
    _, loss_vote, _ = pvnet_loss(seg, vertex, label, target)
    assert loss_vote.item() == pytest.approx(0.125 / 2)  # per image: 0.125 in half the channels


def test_a_few_steps_lower_the_loss(tiny_data):
    from pvnet_data import open_dataset
    from pvnet_data.pvnet.data import PVNetData, class_table

    ds = open_dataset(tiny_data)
    classes = class_table([ds])
    data = PVNetData([ds], [(0, j) for j in range(4)], classes, (64, 64), None)
    batch = torch.utils.data.default_collate([data[i] for i in range(4)])
    torch.manual_seed(0)
    model = PVNet(classes.num_classes, classes.num_keypoints)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(25):
        seg, vertex = model(normalize(batch["image"]))
        loss, _, _ = pvnet_loss(seg, vertex, batch["label"], batch["vertex"])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0], losses


@pytest.mark.slow
def test_the_gpu_paths_run_on_a_cpu(tiny_data):
    """What a GPU run turns on (channels-last images, bfloat16 autocast in the
    step and in validation, torch.compile) runs here first, so that the first
    GPU user does not meet its first execution: the compiled graph is traced
    by dynamo and AOTAutograd (backend aot_eager; the GPU's inductor code is
    not made here), and the steps learn as the eager float32 ones do."""
    from pvnet_data import open_dataset
    from pvnet_data.pvnet.data import PVNetData, class_table
    from pvnet_data.pvnet.hooks import validate
    from pvnet_data.pvnet.train import Dist
    from pvnet_data.pvnet.trainer import Trainer

    ds = open_dataset(tiny_data)
    classes = class_table([ds])
    data = PVNetData([ds], [(0, j) for j in range(8)], classes, (64, 64), None)
    spec = TrainSpec(epochs=1, batch_size=4, workers=0, input_size=(64, 64))
    cpu = torch.device("cpu")
    runs = {}
    for name, amp, layout, compiled in (("eager", None, False, False), ("gpu-like", torch.bfloat16, True, True)):
        torch.manual_seed(0)
        model = PVNet(classes.num_classes, classes.num_keypoints)
        if layout:
            model.to(memory_format=torch.channels_last)
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=1)
        scaler = torch.amp.GradScaler("cpu", enabled=False)
        net = torch.compile(model, backend="aot_eager") if compiled else model
        trainer = Trainer(model, opt, sched, scaler, data, spec, cpu, Dist(), [], net=net, amp_dtype=amp,
                          progress=False, channels_last=layout)
        batch = next(iter(trainer.loader(0)))
        losses = []
        for _ in range(6):
            trainer.run_step(batch)
            losses.append(trainer.last["loss"])
        trainer.after_train_cleanup()
        loader = torch.utils.data.DataLoader(data, batch_size=4)
        metrics = validate(model, loader, classes, cpu, max_samples=4, amp_dtype=amp)
        runs[name] = losses, metrics
    for name, (losses, metrics) in runs.items():
        assert np.isfinite(losses).all() and losses[-1] < losses[0], (name, losses)
        assert all(np.isfinite(v) for v in metrics.values() if isinstance(v, float)), (name, metrics)
    # bfloat16 has 8 bits of mantissa: the first loss agrees with float32's to a few per cent.
    assert abs(runs["gpu-like"][0][0] - runs["eager"][0][0]) < 0.05 * runs["eager"][0][0]
