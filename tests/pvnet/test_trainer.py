"""The bundled PVNet trainer: targets against geometry, consistent augmentation,
learning, resumption and checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the trainer needs torch (the train extra)")

from pvnet_data.pvnet.augment import augment, warp_points  # noqa: E402
from pvnet_data.pvnet.model import PVNet, load_backbone_weights, normalize  # noqa: E402
from pvnet_data.pvnet.symmetry import canonical_pose, symmetry_transforms  # noqa: E402
from pvnet_data.pvnet.targets import class_labels, vector_targets  # noqa: E402
from pvnet_data.errors import PvnetDataError  # noqa: E402
from pvnet_data.pvnet.checkpoint import load_model  # noqa: E402
from pvnet_data.pvnet.train import pvnet_loss, resume, train  # noqa: E402
from pvnet_data.spec import AugmentSpec, TrainSpec  # noqa: E402
from pvnet_data.geometry import project_points, rotation_about_axis  # noqa: E402


def test_vectors_point_at_the_keypoints():
    mask = np.zeros((40, 50), np.uint16)
    mask[10:20, 5:15] = 1
    mask[25:35, 30:45] = 2
    kps = [np.array([[12.3, 14.8], [-30.0, 70.0], [49.5, 0.2]]), np.array([[100.0, -20.0], [36.4, 30.7], [0, 0]])]
    v = vector_targets(mask, kps)
    assert v.shape == (3, 2, 40, 50)
    for inst, kp in enumerate(kps):
        ys, xs = np.nonzero(mask == inst + 1)
        for k, (u, w) in enumerate(kp):
            d = np.stack([u - xs, w - ys], 1)
            vec = v[k, :, ys, xs]  # (P, 2): advanced indices come first
            np.testing.assert_allclose(np.linalg.norm(vec, axis=1), 1.0, atol=1e-6)
            np.testing.assert_allclose(d[:, 0] * vec[:, 1] - d[:, 1] * vec[:, 0], 0.0, atol=1e-4)  # parallel
            assert np.all((d * vec).sum(1) > 0)  # and towards it
    assert np.all(v[:, :, mask == 0] == 0)
    np.testing.assert_array_equal(class_labels(mask, [4, 1])[mask == 1], 5)


def test_augmentation_moves_pixels_and_keypoints_alike():
    rng = np.random.default_rng(0)
    spec = AugmentSpec(rotate_p=1.0, rotate_deg=(-40, 40), color_p=0.0, blur_p=0.0)
    for seed in range(10):
        rgb = np.zeros((120, 160, 3), np.uint8)
        mask = np.zeros((120, 160), np.uint16)
        mask[40:80, 50:100] = 1
        kp = rng.uniform([55, 45], [95, 75])
        ix, iy = int(round(kp[0])), int(round(kp[1]))
        rgb[iy - 1:iy + 2, ix - 1:ix + 2] = 255  # a bright dot at the keypoint
        kp = np.array([[ix, iy]], float)
        sample = {"rgb": rgb, "mask": mask, "instances": [{"bbox_visib": [50, 40, 50, 40]}]}
        img, m, kps, M = augment(np.random.default_rng(seed), sample, [kp], (64, 64), spec)
        gray = img.astype(float).sum(-1)
        if gray.max() < 200:
            continue
        yy, xx = np.nonzero(gray > 0.5 * gray.max())
        w = gray[yy, xx]
        np.testing.assert_allclose([np.sum(xx * w) / w.sum(), np.sum(yy * w) / w.sum()], kps[0][0], atol=0.6)
        np.testing.assert_allclose(kps[0], warp_points(M, kp))
        assert m[int(round(kps[0][0][1])), int(round(kps[0][0][0]))] == 1  # the mask moved with it


def test_symmetric_poses_share_one_canonical_pose():
    transforms = symmetry_transforms(discrete=[np.diag([-1.0, -1.0, 1.0, 1.0]).ravel().tolist()])  # 180 deg about z
    rng = np.random.default_rng(3)
    kp3 = rng.normal(size=(9, 3)) * 0.05
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    for _ in range(20):
        R = rotation_about_axis(rng.normal(size=3), rng.uniform(0, np.pi))
        t = np.array([0.0, 0.0, 0.8])
        R2 = R @ rotation_about_axis([0, 0, 1], np.pi)  # the same view of the symmetric object
        a, b = canonical_pose(R, t, transforms), canonical_pose(R2, t, transforms)
        np.testing.assert_allclose(a[0], b[0], atol=1e-9)
        np.testing.assert_allclose(project_points(kp3, K, *a), project_points(kp3, K, *b), atol=1e-6)
    c = symmetry_transforms(continuous=[{"axis": [0, 0, 1], "offset": [0, 0, 0]}])
    R = rotation_about_axis([1, 0, 0], 0.4)
    ra = canonical_pose(R @ rotation_about_axis([0, 0, 1], 1.0), np.zeros(3), c)[0]
    rb = canonical_pose(R @ rotation_about_axis([0, 0, 1], -2.0), np.zeros(3), c)[0]
    assert np.degrees(np.arccos(np.clip((np.trace(ra.T @ rb) - 1) / 2, -1, 1))) < 1.5  # one step of 360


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


def test_model_shapes_and_backbone_weights(tmp_path):
    model = PVNet(num_classes=2, num_keypoints=9)
    seg, vertex = model(torch.zeros(1, 3, 64, 96))
    assert seg.shape == (1, 3, 64, 96) and vertex.shape == (1, 2, 9, 2, 64, 96)
    other = PVNet(2, 9)
    state = {k: v.clone() + 1 for k, v in other.backbone.state_dict().items()}
    state["fc.weight"] = torch.zeros(1000, 512)
    torch.save(state, tmp_path / "resnet18.pth")
    loaded = load_backbone_weights(model, tmp_path / "resnet18.pth")
    assert "layer4.1.conv2.weight" in loaded and "fc.weight" not in loaded
    torch.testing.assert_close(model.backbone.conv1.weight, state["conv1.weight"])
    state["conv1.weight"] = torch.zeros(64, 3, 3, 3)
    torch.save(state, tmp_path / "bad.pth")
    with pytest.raises(PvnetDataError, match="shape mismatch at conv1.weight"):
        load_backbone_weights(model, tmp_path / "bad.pth")


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    import yaml

    from pvnet_data import render_dataset
    from pvnet_data.spec import load_spec
    from pvnet_data.renderers import RendererFactory

    from conftest import tiny_spec_dict

    tmp = tmp_path_factory.mktemp("train")
    d = tiny_spec_dict(tmp / "data")
    d["renders"] = {"count": 12, "viewpoints": {"distance_m": [0.25, 0.35]}}
    (tmp / "s.yaml").write_text(yaml.safe_dump(d))
    return render_dataset(load_spec(tmp / "s.yaml"), RendererFactory("osmesa", 1), workers=1, progress=False)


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


def test_batched_vector_field_equals_the_per_sample_targets():
    """The trainer's targets, made per batch in torch (several instances, padded
    keypoint rows, keypoints far outside the crop), equal the numpy reference."""
    from pvnet_data.pvnet.targets import vector_field

    rng = np.random.default_rng(4)
    masks, rows, want = [], [], []
    for n_inst in (2, 1, 0):
        mask = np.zeros((40, 56), np.uint16)
        if n_inst >= 1:
            mask[5:30, 8:40] = 1
            mask[rng.random(mask.shape) < 0.3] = 0
        if n_inst >= 2:
            mask[28:39, 30:55] = 2
        kps = [np.concatenate([rng.uniform(-800, 800, (4, 2)), rng.uniform(0, 56, (5, 2))]) for _ in range(n_inst)]
        want.append(vector_targets(mask, kps) if kps else np.zeros((9, 2, 40, 56), np.float32))
        table = np.full((3, 9, 2), np.nan)
        if kps:
            table[:n_inst] = kps
        masks.append(mask)
        rows.append(table)
    got = vector_field(torch.from_numpy(np.stack(masks).astype(np.uint8)), torch.from_numpy(np.stack(rows)))
    assert got.dtype == torch.float32 and got.shape == (3, 9, 2, 40, 56)
    np.testing.assert_allclose(got.numpy(), np.stack(want), atol=3e-7, rtol=0)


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


def test_resumed_run_continues_from_the_same_state(tiny_data, tmp_path):
    spec = TrainSpec(epochs=2, batch_size=2, input_size=(64, 64), steps_per_epoch=2, workers=0, val_fraction=0.2,
                     val_samples=2, log_every=1)
    straight = train(spec, [tiny_data], [], tmp_path / "straight", progress=False)
    first = train(spec.model_copy(update={"epochs": 1}), [tiny_data], [], tmp_path / "resumed", progress=False)
    train(spec, [tiny_data], [], first, resume=True, progress=False)
    a = torch.load(straight / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=True)
    assert a["epoch"] == b["epoch"] == 1 and a["step"] == b["step"]
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=1e-5, atol=1e-6)
    rows = [json.loads(x) for x in (straight / "metrics.jsonl").read_text().splitlines()]
    train_rows = [r for r in rows if r["kind"] == "train"]
    assert {"epoch", "step", "loss", "loss_vote", "loss_seg", "img_per_s", "data_wait_pct"} <= set(train_rows[0])
    assert all(r["img_per_s"] > 0 and 0 <= r["data_wait_pct"] <= 100 for r in train_rows)
    assert any(r["kind"] == "val" and "val_kp_err_px" in r and "val_iou" in r for r in rows)
    assert (straight / "loss.png").stat().st_size > 1000
    settings = json.loads((straight / "settings.json").read_text())
    assert settings["num_val"] >= 1 and settings["num_train"] + settings["num_val"] == 12  # held out, not shared
    env = json.loads((straight / "environment.json").read_text())
    assert env["torch"] == torch.__version__

    with pytest.raises(PvnetDataError, match="holds a run already"):
        train(spec, [tiny_data], [], straight, progress=False)
    with pytest.raises(PvnetDataError, match="other settings"):
        train(spec.model_copy(update={"lr": 0.5}), [tiny_data], [], straight, resume=True, progress=False)

    # A checkpoint loads into a fresh model and gives the same outputs.
    model, classes = load_model(straight)
    fresh = PVNet(classes.num_classes, classes.num_keypoints)
    fresh.load_state_dict(a["model"])
    fresh.eval()
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        for u, v in zip(model(x), fresh(x)):
            torch.testing.assert_close(u, v)


def test_distributed_training_under_torchrun(tiny_data, tmp_path):
    """Two processes on the CPU (gloo): one run folder, written by rank 0."""
    import os
    import subprocess
    import sys

    from conftest import REPO

    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", str(REPO / "cli.py"),
                        "train", "--data", str(tiny_data), "--out", str(tmp_path / "ddp"), "--epochs", "1",
                        "--batch-size", "2", "--steps-per-epoch", "2", "--input-size", "64x64", "--workers", "0",
                        "--quiet"], capture_output=True, text=True, timeout=600,
                       env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.count("wrote") == 1
    ckpt = torch.load(tmp_path / "ddp" / "checkpoint.pt", weights_only=True)
    assert ckpt["epoch"] == 0 and ckpt["step"] == 2


def test_resume_changes_only_epochs_and_workers(tiny_data, tmp_path):
    spec = TrainSpec(epochs=1, batch_size=2, input_size=(64, 64), steps_per_epoch=1, workers=0, val_samples=1,
                     val_pose_samples=0, log_every=1)
    run = train(spec, [tiny_data], [], tmp_path / "run", progress=False)
    for given in ({"batch_size": 4}, {"steps_per_epoch": 3, "epochs": 2}, {"input_size": [32, 32]},
                  {"backbone_weights": "r.pth"}, {"set": ["lr=0.1"]}, {"data": [str(tiny_data)]},
                  {"val": [str(tiny_data)]}, {"spec": "s.yaml"}):
        with pytest.raises(PvnetDataError, match="only epochs and workers can change") as err:
            resume(run, given, progress=False)
        for name in given:
            if name != "epochs":
                assert name in str(err.value)
    before = json.loads((run / "settings.json").read_text())
    assert before["train"]["epochs"] == 1
    resume(run, {"epochs": 2, "workers": 1, "batch_size": None, "set": []}, progress=False)
    after = json.loads((run / "settings.json").read_text())
    assert after["train"]["epochs"] == 2 and after["train"]["workers"] == 1
    assert load_model(run)[0] is not None
    assert torch.load(run / "checkpoint.pt", weights_only=True)["epoch"] == 1


class _Payload:
    """Stands for any object a tampered file could make torch.load build."""

    def __reduce__(self):
        return (print, ("this ran while loading",))


def test_a_tampered_model_file_is_refused(tmp_path):
    model = PVNet(1, 3)
    classes = {"obj_ids": [1], "keypoints_3d": [[[0.0, 0.0, 0.0]] * 3], "diameters": [0.1], "names": ["a"]}
    torch.save({"model": model.state_dict(), "classes": classes, "epoch": 0, "extra": _Payload()},
               tmp_path / "model.pt")
    with pytest.raises(PvnetDataError, match="model.pt: not a pvnet-data model file") as err:
        load_model(tmp_path)
    assert "weights_only" not in str(err.value)  # never the advice to unpickle it
    torch.save({"model": model.state_dict(), "classes": classes, "epoch": 0, "input_size": [64, 64]},
               tmp_path / "model.pt")
    _, table = load_model(tmp_path)  # the same file without the object loads
    assert table.obj_ids == (1,)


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
