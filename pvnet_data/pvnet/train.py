"""Training PVNet: a small loop with checkpoints, JSON-lines metrics, validation
on held-out data, resumption, mixed precision on a GPU and
DistributedDataParallel under torchrun.

Layout of a run folder::

    RUN/settings.json      what was asked (train settings, data sets and their hashes, classes)
    RUN/environment.json   Python, torch, device, pvnet-data version, command line
    RUN/checkpoint.pt      the latest epoch: model, optimizer, scheduler, RNG states
    RUN/model.pt           the latest weights with the class table, for evaluate and predict
    RUN/metrics.jsonl      one JSON object per logged step and per validation
    RUN/loss.png           the loss curves (and validation metrics)
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from pvnet_data import __version__
from pvnet_data.store.dataset import open_dataset
from pvnet_data.errors import PvnetDataError
from pvnet_data.pvnet.data import ClassTable, PVNetData, class_table, split_items
from pvnet_data.pvnet.model import PVNet, load_backbone_weights, normalize


def pvnet_loss(seg, vertex, label, target):
    """``(loss, loss_vote, loss_seg)``: smooth L1 on the vectors of each object pixel
    (the channels of its class), normalized per image by its object pixels, and
    softmax cross-entropy on the labels."""
    loss_seg = F.cross_entropy(seg, label)
    B, C, K, _, H, W = vertex.shape
    obj = (label > 0).to(vertex.dtype)
    cls = (label - 1).clamp_min(0)
    idx = cls[:, None, None, None].expand(B, 1, K, 2, H, W)
    pred = vertex.gather(1, idx)[:, 0]  # (B, K, 2, H, W)
    diff = F.smooth_l1_loss(pred, target, reduction="none", beta=1.0) * obj[:, None, None]
    per_image = diff.sum((1, 2, 3, 4)) / (obj.sum((1, 2)).clamp_min(1.0) * K * 2)
    loss_vote = per_image.mean()
    return loss_vote + loss_seg, loss_vote, loss_seg


@dataclass
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def _setup_distributed(device_arg: str | None) -> tuple[Dist, torch.device]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1:
        import torch.distributed as dist

        local = int(os.environ.get("LOCAL_RANK", "0"))
        use_cuda = torch.cuda.is_available() and device_arg != "cpu"
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
        device = torch.device(f"cuda:{local}") if use_cuda else torch.device("cpu")
        if use_cuda:
            torch.cuda.set_device(device)
        return Dist(dist.get_rank(), world, local), device
    if device_arg:
        device = torch.device(device_arg)
    else:
        device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return Dist(), device


def _environment(device) -> dict:
    env = {"python": sys.version.split()[0], "platform": platform.platform(), "torch": torch.__version__,
           "numpy": np.__version__, "pvnet_data": __version__, "device": str(device), "argv": sys.argv,
           "threads": torch.get_num_threads()}
    if device.type == "cuda":
        env["gpu"] = torch.cuda.get_device_name(device)
    return env


def _atomic_save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + f".tmp-{os.getpid()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _write_json(path: Path, data) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)


def plot_metrics(run: Path) -> Path:
    """Draw RUN/loss.png from RUN/metrics.jsonl."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    train = [r for r in rows if r.get("kind") == "train"]
    val = [r for r in rows if r.get("kind") == "val"]
    fig, axes = plt.subplots(1, 2 if val else 1, figsize=(11 if val else 6, 4), squeeze=False)
    ax = axes[0, 0]
    for key in ("loss", "loss_vote", "loss_seg"):
        ax.plot([r["step"] for r in train], [r[key] for r in train], label=key)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_title("training loss")
    ax.legend()
    if val:
        ax = axes[0, 1]
        ax.plot([r["epoch"] for r in val], [r["val_kp_err_px"] for r in val], "o-", label="keypoint error (px)")
        ax.set_xlabel("epoch")
        ax.set_ylabel("pixels")
        ax2 = ax.twinx()
        ax2.plot([r["epoch"] for r in val], [r["val_iou"] for r in val], "s--", color="tab:green", label="IoU")
        ax2.set_ylim(0, 1)
        ax2.set_ylabel("IoU")
        ax.set_title("validation")
        ax.legend(loc="upper left")
        ax2.legend(loc="upper right")
    fig.tight_layout()
    out = run / "loss.png"
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


@torch.no_grad()
def validate(model, loader, classes: ClassTable, device, max_samples: int) -> dict:
    """Segmentation IoU per class (averaged) and keypoint error (pixels, from RANSAC
    voting over the predicted mask) of each crop's first instance."""
    from pvnet_data.pvnet.voting import ransac_vote

    model.eval()
    inter = np.zeros(classes.num_classes)
    union = np.zeros(classes.num_classes)
    errors, missed, seen = [], 0, 0
    for batch in loader:
        seg, vertex = model(normalize(batch["image"].to(device)))
        pred = seg.argmax(1).cpu()
        label = batch["label"]
        for c in range(classes.num_classes):
            p, g = pred == c + 1, label == c + 1
            inter[c] += (p & g).sum().item()
            union[c] += (p | g).sum().item()
        for b in range(pred.shape[0]):
            c = int(batch["class"][b])
            if c < 0:
                continue
            seen += 1
            m = pred[b] == c + 1
            if m.sum() < 10:
                missed += 1
                continue
            field = vertex[b, c].float()
            field = field / field.norm(dim=1, keepdim=True).clamp_min(1e-9)
            r = ransac_vote(m.to(field.device), field, seed=seen)
            gt = batch["keypoints"][b].to(r.winner.device)
            errors.append(float((r.winner - gt).norm(dim=-1).mean()))
        if seen >= max_samples:
            break
    model.train()
    iou = inter / np.maximum(union, 1)
    return {"val_iou": float(iou[union > 0].mean()) if (union > 0).any() else 0.0,
            "val_kp_err_px": float(np.mean(errors)) if errors else float("nan"),
            "val_kp_err_median_px": float(np.median(errors)) if errors else float("nan"),
            "val_found": float(len(errors) / max(seen, 1)), "val_samples": seen}


@torch.no_grad()
def pose_validation(model, classes: ClassTable, val_data: PVNetData, device, max_samples: int) -> dict:
    """ADD(-S) accuracy (10 % of the diameter) and 2D projection accuracy (5 px) on
    up to ``max_samples`` whole validation images (uncropped, so that K holds)."""
    from pvnet_data import metrics
    from pvnet_data.assets.models import load_mesh
    from pvnet_data.pvnet.evaluate import _match, predict_poses

    model.eval()
    points, adds, projs = {}, [], []
    for n, (d, j) in enumerate(val_data.items[:max_samples]):
        ds = val_data.datasets[d]
        s = ds[j]
        known = [x for x in s["instances"] if x["obj_id"] in classes.obj_ids]
        preds = predict_poses(model, classes, s["rgb"], s["K"], device, seed=n)
        for g, p in _match(known, preds):
            inst = known[g]
            info = ds.objects[inst["obj_id"]]
            if inst["obj_id"] not in points:
                points[inst["obj_id"]] = np.asarray(load_mesh(info["model_path"], "m").vertices)
            pts = points[inst["obj_id"]]
            if p is None:
                adds.append(np.inf)
                projs.append(np.inf)
                continue
            err = metrics.add_or_adds(p["R"], p["t"], inst["R"], inst["t"], pts, bool(info.get("symmetric")))
            adds.append(err / info["diameter"])
            projs.append(metrics.proj2d(p["R"], p["t"], inst["R"], inst["t"], inst["K"], pts))
    model.train()
    return {"val_add_s_10": metrics.accuracy(adds, 0.1), "val_proj_5px": metrics.accuracy(projs, 5.0),
            "val_pose_instances": len(adds)}


def train(train_spec, data_paths: list[Path], val_paths: list[Path], out: Path, resume: bool = False,
          device: str | None = None, progress: bool = True) -> Path:
    """Train PVNet on ``data_paths`` (data set folders or parts), validating on
    ``val_paths`` or on a held-out share of the data (never on training images)."""
    from tqdm import tqdm

    dist_info, dev = _setup_distributed(device)
    out = Path(out)
    settings = {"train": train_spec.model_dump(mode="json"), "data": [str(p) for p in data_paths],
                "val": [str(p) for p in val_paths]}
    if resume:
        if not (out / "checkpoint.pt").is_file():
            raise PvnetDataError(f"{out}: --resume: no checkpoint.pt here to resume from")
        saved = json.loads((out / "settings.json").read_text())
        changed = [k for k in ("data", "val") if saved[k] != settings[k]] + \
            [k for k, v in settings["train"].items() if k != "epochs" and saved["train"].get(k) != v]
        if changed:
            raise PvnetDataError(f"{out}: --resume: the run was started with other settings ({', '.join(changed)}); "
                                 "resume with the same ones or start a new --out")
    elif (out / "checkpoint.pt").exists():
        raise PvnetDataError(f"{out}: holds a run already; pass --resume to continue it, or choose another --out")

    datasets = [open_dataset(p) for p in data_paths]
    val_sets = [open_dataset(p) for p in val_paths]
    classes = class_table(datasets + val_sets)
    items, held = split_items(datasets, train_spec.val_fraction, train_spec.seed)
    if val_sets:
        val_data = PVNetData(val_sets, [(d, j) for d, ds in enumerate(val_sets) for j in range(len(ds))], classes,
                             train_spec.input_size, None, train_spec.seed)
    elif held:
        val_data = PVNetData(datasets, held, classes, train_spec.input_size, None, train_spec.seed)
    else:
        val_data = None
    if not items:
        raise PvnetDataError(f"{data_paths[0] if data_paths else out}: no training samples")
    train_data = PVNetData(datasets, items, classes, train_spec.input_size, train_spec.augment, train_spec.seed)
    settings["classes"] = classes.to_json()
    settings["data_hashes"] = [ds.manifest["spec_hash"] for ds in datasets]
    settings["val_hashes"] = [ds.manifest["spec_hash"] for ds in val_sets]
    settings["num_train"], settings["num_val"] = len(items), len(val_data) if val_data else 0

    torch.manual_seed(train_spec.seed)
    model = PVNet(classes.num_classes, classes.num_keypoints)
    if train_spec.backbone_weights is not None:
        load_backbone_weights(model, train_spec.backbone_weights)
    model.to(dev)
    optimizer = torch.optim.Adam(model.parameters(), lr=train_spec.lr, weight_decay=train_spec.weight_decay)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=train_spec.lr_step_epochs,
                                                gamma=train_spec.lr_gamma)
    use_amp = train_spec.amp and dev.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    start_epoch, step = 0, 0
    if resume:
        ckpt = torch.load(out / "checkpoint.pt", map_location=dev, weights_only=False)
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        scaler.load_state_dict(ckpt["scaler"])
        torch.set_rng_state(ckpt["torch_rng"])
        start_epoch, step = ckpt["epoch"] + 1, ckpt["step"]
    net = model
    if dist_info.world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[dev.index] if dev.type == "cuda" else None)
    if dist_info.main:
        out.mkdir(parents=True, exist_ok=True)
        _write_json(out / "settings.json", settings)
        _write_json(out / "environment.json", _environment(dev))
    metrics = open(out / "metrics.jsonl", "a") if dist_info.main else None
    loader_kw = dict(batch_size=train_spec.batch_size, num_workers=train_spec.workers, drop_last=False,
                     pin_memory=dev.type == "cuda")
    try:
        for epoch in range(start_epoch, train_spec.epochs):
            train_data.epoch = epoch
            order = np.random.default_rng([train_spec.seed, epoch]).permutation(len(train_data))
            order = order[dist_info.rank::dist_info.world]
            if train_spec.steps_per_epoch:
                order = order[:train_spec.steps_per_epoch * train_spec.batch_size]
            loader = torch.utils.data.DataLoader(train_data, sampler=order.tolist(), **loader_kw)
            bar = tqdm(loader, desc=f"epoch {epoch + 1}/{train_spec.epochs}", unit="batch",
                       disable=not (progress and dist_info.main), dynamic_ncols=True)
            t_last, seen = time.perf_counter(), 0
            for batch in bar:
                image = normalize(batch["image"].to(dev, non_blocking=True))
                label = batch["label"].to(dev, non_blocking=True)
                target = batch["vertex"].to(dev, non_blocking=True)
                with torch.autocast(dev.type, dtype=torch.float16, enabled=use_amp):
                    seg, vertex = net(image)
                loss, loss_vote, loss_seg = pvnet_loss(seg.float(), vertex.float(), label, target)
                optimizer.zero_grad(set_to_none=True)
                scaler.scale(loss).backward()
                scaler.step(optimizer)
                scaler.update()
                step += 1
                seen += image.shape[0]
                bar.set_postfix(loss=f"{loss.item():.4f}", vote=f"{loss_vote.item():.4f}", seg=f"{loss_seg.item():.4f}")
                if metrics is not None and (step % train_spec.log_every == 0 or step == 1):
                    now = time.perf_counter()
                    metrics.write(json.dumps({"kind": "train", "epoch": epoch, "step": step, "loss": loss.item(),
                                              "loss_vote": loss_vote.item(), "loss_seg": loss_seg.item(),
                                              "lr": optimizer.param_groups[0]["lr"],
                                              "img_per_s": seen * dist_info.world / max(now - t_last, 1e-9)}) + "\n")
                    metrics.flush()
                    t_last, seen = now, 0
            scheduler.step()
            if dist_info.world > 1:
                import torch.distributed as dist

                dist.barrier()
            if not dist_info.main:
                continue
            ckpt = {"model": model.state_dict(), "optimizer": optimizer.state_dict(),
                    "scheduler": scheduler.state_dict(), "scaler": scaler.state_dict(), "epoch": epoch, "step": step,
                    "torch_rng": torch.get_rng_state(), "settings": settings}
            _atomic_save(ckpt, out / "checkpoint.pt")
            _atomic_save({"model": model.state_dict(), "classes": classes.to_json(), "epoch": epoch,
                          "input_size": list(train_spec.input_size)}, out / "model.pt")
            if val_data is not None and ((epoch + 1) % train_spec.val_every == 0 or epoch + 1 == train_spec.epochs):
                vloader = torch.utils.data.DataLoader(val_data, batch_size=train_spec.batch_size,
                                                      num_workers=train_spec.workers)
                result = validate(model, vloader, classes, dev, train_spec.val_samples)
                if train_spec.val_pose_samples:
                    result.update(pose_validation(model, classes, val_data, dev, train_spec.val_pose_samples))
                metrics.write(json.dumps({"kind": "val", "epoch": epoch, "step": step, **result}) + "\n")
                metrics.flush()
                if progress:
                    pose = (f"; ADD(-S) {100 * result['val_add_s_10']:.1f} %, 2D projection "
                            f"{100 * result['val_proj_5px']:.1f} % on {result['val_pose_instances']} instances"
                            if "val_add_s_10" in result else "")
                    print(f"epoch {epoch + 1}: validation IoU {result['val_iou']:.3f}, keypoint error "
                          f"{result['val_kp_err_px']:.2f} px (median {result['val_kp_err_median_px']:.2f}) "
                          f"on {result['val_samples']} held-out samples{pose}", file=sys.stderr)
            plot_metrics(out)
    finally:
        if metrics is not None:
            metrics.close()
        if dist_info.world > 1:
            import torch.distributed as dist

            dist.destroy_process_group()
    return out


def load_model(run: str | Path, device: str | torch.device = "cpu") -> tuple[PVNet, ClassTable]:
    """The trained model of a run folder (or a model.pt file) and its class table."""
    path = Path(run)
    path = path / "model.pt" if path.is_dir() else path
    if not path.is_file():
        raise PvnetDataError(f"{path}: no trained model here (expected RUN/model.pt from pvnet-data train)")
    state = torch.load(path, map_location=device, weights_only=False)
    classes = ClassTable.from_json(state["classes"])
    model = PVNet(classes.num_classes, classes.num_keypoints)
    model.load_state_dict(state["model"])
    return model.to(device).eval(), classes
