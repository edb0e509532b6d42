"""Milliseconds per image for each stage of PVNet inference, on this machine's CPU
(or --device cuda): RANSAC voting (9 keypoints, 128 hypotheses a round, a
640x480 mask of typical size), the keypoint distributions, EPnP, the
uncertainty-driven PnP and the network forward pass at 480x640. Voting is
compared with a straightforward per-keypoint NumPy loop of the same algorithm
(same pairs drawn, same rounds, all pixels voting), measured in the same run.

    .venv/bin/python benchmarks/inference.py [--repeat 10] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def numpy_voting(mask, field, num_hypotheses=128, threshold=0.99, rounds=2, seed=0):
    """The plain version: one keypoint at a time, every object pixel votes."""
    ys, xs = np.nonzero(mask)
    coords = np.stack([xs, ys], 1).astype(np.float64)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(field.shape[0]):
        d = field[k][:, ys, xs].T.astype(np.float64)
        best, best_v = None, -1
        for _ in range(rounds):
            i = rng.integers(0, len(xs), num_hypotheses)
            j = rng.integers(0, len(xs), num_hypotheses)
            for a, b in zip(i, j):
                A = np.array([d[a], -d[b]]).T
                if abs(np.linalg.det(A)) < 1e-6:
                    continue
                s = np.linalg.solve(A, coords[b] - coords[a])
                h = coords[a] + s[0] * d[a]
                to_h = h - coords
                cos = (to_h * d).sum(1) / np.maximum(np.linalg.norm(to_h, axis=1), 1e-9)
                v = int((cos >= threshold).sum())
                if v > best_v:
                    best, best_v = h, v
        out.append(best)
    return np.array(out)


def timed(fn, repeat):
    fn()  # warm-up
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    return 1000.0 * (time.perf_counter() - t0) / repeat


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    import torch

    from pvnet_data.geometry import project_points, rotation_about_axis
    from pvnet_data.pvnet.model import PVNet, normalize
    from pvnet_data.pvnet.pnp import epnp, uncertainty_pnp
    from pvnet_data.pvnet.voting import ransac_vote

    dev = torch.device(args.device)
    H, W = 480, 640
    yy, xx = np.mgrid[0:H, 0:W]
    mask = (xx - 330) ** 2 / 60 ** 2 + (yy - 250) ** 2 / 45 ** 2 < 1  # about 8,500 pixels: LINEMOD-sized
    rng = np.random.default_rng(0)
    X = rng.normal(size=(9, 3)) * 0.04
    K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
    R, t = rotation_about_axis([1, 2, 3], 0.8), np.array([0.01, 0.02, 0.8])
    kps = project_points(X, K, R, t)
    field = np.zeros((9, 2, H, W), np.float32)
    for k, (u, v) in enumerate(kps):
        ang = np.arctan2(v - yy, u - xx) + rng.normal(0, 0.02, (H, W))
        field[k, 0], field[k, 1] = np.cos(ang), np.sin(ang)
    tf, tm = torch.from_numpy(field).to(dev), torch.from_numpy(mask).to(dev)
    sync = (lambda: torch.cuda.synchronize()) if dev.type == "cuda" else (lambda: None)

    def vote_once():
        r = ransac_vote(tm, tf, seed=0)
        sync()
        return r

    r = vote_once()
    rows = {"pixels": int(mask.sum()), "rounds": r.rounds}
    rows["voting_ms"] = timed(vote_once, args.repeat)
    rows["numpy_loop_voting_ms"] = timed(lambda: numpy_voting(mask, field, rounds=r.rounds), max(1, args.repeat // 5))
    rows["voting_speedup"] = rows["numpy_loop_voting_ms"] / rows["voting_ms"]
    mean, cov = r.mean.cpu().numpy().astype(np.float64), r.cov.cpu().numpy().astype(np.float64)
    rows["keypoint_error_px"] = float(np.linalg.norm(mean - kps, axis=1).mean())

    # The distribution step of ransac_vote on its own: the vote-weighted covariance
    # of all hypotheses (rounds x 128 per keypoint) about the winner.
    n_h = r.rounds * 128
    hyps = torch.randn(9, n_h, 2, device=dev) * 5 + r.winner[:, None]
    votes = torch.randint(0, 4096, (9, n_h), device=dev).float()

    def dist_once():
        keep = votes >= 0.5 * votes.max(1, keepdim=True).values
        wgt = torch.where(keep, votes, torch.zeros_like(votes))
        diff = hyps - r.winner[:, None]
        out = torch.einsum("nh,nhi,nhj->nij", wgt, diff, diff) / wgt.sum(1)[:, None, None]
        sync()
        return out

    rows["distribution_ms"] = timed(dist_once, args.repeat * 10)
    rows["epnp_ms"] = timed(lambda: epnp(X, mean, K), args.repeat * 10)
    rows["uncertainty_pnp_ms"] = timed(lambda: uncertainty_pnp(X, mean, cov, K), args.repeat * 10)
    model = PVNet(1, 9).to(dev).eval()
    image = torch.zeros(1, H, W, 3, dtype=torch.uint8, device=dev)

    def forward():
        with torch.no_grad():
            out = model(normalize(image))
        sync()
        return out

    rows["forward_480x640_ms"] = timed(forward, max(2, args.repeat // 2))
    rows["device"] = str(dev) if dev.type == "cpu" else torch.cuda.get_device_name(dev)
    rows["threads"] = torch.get_num_threads()
    for k, v in rows.items():
        print(f"{k:<24} {v:.2f}" if isinstance(v, float) else f"{k:<24} {v}")
    print("(paper, GTX 1080 Ti: voting 22.8 ms, uncertainty PnP 3.1 ms, forward 3.3 ms)")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
