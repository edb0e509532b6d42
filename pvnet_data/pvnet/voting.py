"""RANSAC voting for keypoints from a unit-vector field (PVNet, Sec. 3.1), in torch.

Batched over keypoints and hypotheses, the same code on CPU and GPU. Every
round draws *fresh* pixel pairs (the reference implementation draws them once
and re-tests the same hypotheses each round); rounds stop when the standard
RANSAC bound says that, at the best inlier ratio seen, a sample of two inliers
has been drawn with the wanted confidence. Hypotheses are scored on at most
``max_vote_pixels`` object pixels drawn at random (the ranking of hypotheses
needs no more), and the winner is refined by least squares over its inliers
among all pixels.

The keypoint distribution uses the paper's equations (Eq. 4: mean and
covariance of the hypotheses, each weighted by its votes) over the hypotheses
with at least half the winner's votes, centred on the refined winner
(``distribution="winner"``, the default). ``distribution="paper"`` takes every
hypothesis of every round: measured on synthetic fields with 10 % outlier
pixels, the covariance is then dominated by the random intersections of outlier
pairs (traces of ~200 px^2 whatever the noise) and stops growing with the
noise, and for keypoints far outside the object the weighted mean drifts along
the line of sight; the default keeps both in check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["VoteResult", "ransac_vote", "vote", "instance_masks"]


@dataclass
class VoteResult:
    winner: torch.Tensor  # (N, 2) refined best hypothesis per keypoint
    mean: torch.Tensor  # (N, 2) the distribution's mean
    cov: torch.Tensor  # (N, 2, 2) vote-weighted covariance
    inlier_ratio: torch.Tensor  # (N,) the winner's votes / object pixels
    rounds: int


def _as_tensor(x, dtype=None, device=None) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.to(dtype=dtype or x.dtype, device=device or x.device)
    return torch.as_tensor(np.asarray(x), dtype=dtype, device=device)


def _intersections(p1, d1, p2, d2, eps=1e-6):
    """Intersections of lines p1 + a d1 and p2 + b d2 (..., 2); and a validity mask
    (lines not parallel)."""
    det = d1[..., 0] * (-d2[..., 1]) - d1[..., 1] * (-d2[..., 0])
    diff = p2 - p1
    a = (diff[..., 0] * (-d2[..., 1]) - diff[..., 1] * (-d2[..., 0])) / torch.where(det.abs() < eps,
                                                                                    torch.ones_like(det), det)
    return p1 + a[..., None] * d1, det.abs() >= eps


def _count_votes(hyp, coords, dirs, threshold, chunk=1 << 22):
    """Votes (N, H) of each hypothesis (N, H, 2): pixels whose direction points at
    it within the cosine threshold. coords (P, 2), dirs (N, P, 2) unit.

    cos >= c (c > 0) is tested as dot >= 0 and dot^2 >= c^2 |h - p|^2: no roots."""
    N, Hn, _ = hyp.shape
    P = coords.shape[0]
    votes = torch.zeros((N, Hn), dtype=torch.int64, device=hyp.device)
    step = max(1, chunk // max(1, N * Hn))
    c2 = float(threshold) ** 2
    for s in range(0, P, step):
        c = coords[s:s + step]  # (p, 2)
        d = dirs[:, s:s + step]  # (N, p, 2)
        dx = hyp[:, :, None, 0] - c[None, None, :, 0]  # (N, H, p)
        dy = hyp[:, :, None, 1] - c[None, None, :, 1]
        dot = dx * d[:, None, :, 0] + dy * d[:, None, :, 1]
        votes += ((dot > 0) & (dot * dot >= c2 * (dx * dx + dy * dy))).sum(-1)
    return votes


def _refine(point, coords, dirs, threshold):
    """Least-squares point nearest to the inlier lines of ``point`` (N, 2); the
    point itself where the system is singular."""
    to_h = point[:, None, :] - coords[None]
    cos = (to_h * dirs).sum(-1) / to_h.norm(dim=-1).clamp_min(1e-9)
    w = (cos >= threshold).to(coords.dtype)  # (N, P)
    # Normal of each line: n = (-dy, dx); minimise sum (n . (x - p))^2.
    n = torch.stack([-dirs[..., 1], dirs[..., 0]], -1)  # (N, P, 2)
    A = torch.einsum("np,npi,npj->nij", w, n, n)
    b = torch.einsum("np,npi,npj,pj->ni", w, n, n, coords)
    det = torch.linalg.det(A)
    ok = det.abs() > 1e-6 * (A.diagonal(dim1=-2, dim2=-1).sum(-1) ** 2 + 1e-12)
    safe = torch.where(ok[:, None, None], A, torch.eye(2, dtype=A.dtype, device=A.device).expand_as(A))
    x = torch.linalg.solve(safe, b[..., None])[..., 0]
    return torch.where(ok[:, None], x, point)


def ransac_vote(mask, field, num_hypotheses: int = 128, inlier_threshold: float = 0.99, seed: int = 0,
                confidence: float = 0.99, max_rounds: int = 20, min_rounds: int = 2,
                max_vote_pixels: int = 4096, distribution: str = "winner") -> VoteResult:
    """Vote for N keypoints from ``field`` (N, 2, H, W) (x then y components of unit
    vectors towards each keypoint) over the pixels of ``mask`` (H, W) bool.

    Args:
        mask: (H, W) bool, the pixels that vote.
        field: (N, 2, H, W) the vector field.
        num_hypotheses: hypotheses drawn per keypoint and round.
        inlier_threshold: the cosine above which a pixel votes for a hypothesis.
        seed: the seed of the pixel pairs drawn.
        confidence: the RANSAC confidence that ends the rounds.
        max_rounds, min_rounds: bounds on the rounds.
        max_vote_pixels: the most pixels that score hypotheses.
        distribution: ``"winner"`` or ``"paper"`` (see the module's notes).

    Returns:
        A :class:`VoteResult`; NaN keypoints (and covariances) when the mask has
        fewer than two pixels: no answer rather than a made-up one.
    """
    device = field.device if isinstance(field, torch.Tensor) else torch.device("cpu")
    field = _as_tensor(field, torch.float32, device)
    mask = _as_tensor(mask, torch.bool, device)
    N = field.shape[0]
    ys, xs = torch.nonzero(mask, as_tuple=True)
    P = xs.numel()
    nan = torch.full((N, 2), float("nan"), device=device)
    if P < 2:
        return VoteResult(nan, nan, torch.full((N, 2, 2), float("nan"), device=device),
                          torch.zeros(N, device=device), 0)
    coords = torch.stack([xs, ys], -1).to(torch.float32)  # (P, 2) pixel centres
    dirs = field[:, :, ys, xs].permute(0, 2, 1)  # (N, P, 2)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    gen = torch.Generator(device=device)
    gen.manual_seed(int(seed))
    if P > max_vote_pixels:
        sub = torch.randperm(P, generator=gen, device=device)[:max_vote_pixels]
        vote_coords, vote_dirs = coords[sub], dirs[:, sub]
    else:
        vote_coords, vote_dirs = coords, dirs
    best_votes = torch.full((N,), -1, dtype=torch.int64, device=device)
    best = torch.zeros((N, 2), device=device)
    all_h, all_v = [], []
    rounds = 0
    while rounds < max_rounds:
        rounds += 1
        i = torch.randint(0, P, (N, num_hypotheses), generator=gen, device=device)
        j = torch.randint(0, P, (N, num_hypotheses), generator=gen, device=device)
        ar = torch.arange(N, device=device)[:, None]
        hyp, valid = _intersections(coords[i], dirs[ar, i], coords[j], dirs[ar, j])
        valid &= i != j
        votes = _count_votes(hyp, vote_coords, vote_dirs, inlier_threshold)
        votes = torch.where(valid, votes, torch.full_like(votes, -1))
        all_h.append(hyp)
        all_v.append(votes)
        v, k = votes.max(dim=1)
        better = v > best_votes
        best = torch.where(better[:, None], hyp[torch.arange(N, device=device), k], best)
        best_votes = torch.where(better, v, best_votes)
        # RANSAC bound: hypotheses needed so that one is made of two inliers.
        w = (best_votes.clamp_min(0).to(torch.float64) / vote_coords.shape[0]).clamp(1e-6, 1 - 1e-9)
        needed = np.log(1 - confidence) / torch.log1p(-(w ** 2))
        if rounds >= min_rounds and bool((rounds * num_hypotheses >= needed).all()):
            break
    winner = _refine(best, coords, dirs, inlier_threshold)
    mean, cov = _distribution(torch.cat(all_h, 1), torch.cat(all_v, 1).to(torch.float32), winner, best_votes,
                              distribution)
    return VoteResult(winner, mean, cov, best_votes.to(torch.float32) / vote_coords.shape[0], rounds)


def _distribution(hyps, votes, winner, best_votes, distribution: str):
    """The keypoints' distributions from all hypotheses (N, H, 2) and their votes
    (N, H) (Eq. 4; see the module's notes on ``distribution``).

    Returns:
        ``(mean (N, 2), cov (N, 2, 2))``.
    """
    if distribution == "paper":
        weights = votes.clamp_min(0.0)  # invalid (parallel) pairs weigh nothing
        total = weights.sum(1, keepdim=True).clamp_min(1e-9)
        mean = (weights[..., None] * hyps).sum(1) / total
    elif distribution == "winner":
        keep = votes >= 0.5 * best_votes[:, None].to(torch.float32)
        weights = torch.where(keep, votes, torch.zeros_like(votes))
        total = weights.sum(1, keepdim=True).clamp_min(1e-9)
        mean = winner
    else:
        raise ValueError(f"distribution: expected 'paper' or 'winner', got {distribution!r}")
    diff = hyps - mean[:, None, :]
    return mean, torch.einsum("nh,nhi,nhj->nij", weights, diff, diff) / total[..., None]


def vote(mask, field, num_hypotheses: int = 128, inlier_threshold: float = 0.99, seed: int = 0,
         distribution: str = "winner"):
    """Each keypoint's distribution; inputs numpy or torch, outputs numpy. See
    :func:`ransac_vote` for the arguments.

    Returns:
        ``(mean (N, 2), cov (N, 2, 2))``.
    """
    r = ransac_vote(mask, field, num_hypotheses, inlier_threshold, seed, distribution=distribution)
    return r.mean.cpu().numpy().astype(np.float64), r.cov.cpu().numpy().astype(np.float64)


def instance_masks(mask, center_field, inlier_threshold: float = 0.99, num_hypotheses: int = 128,
                   min_pixels: int = 50, max_instances: int = 16, seed: int = 0) -> list[torch.Tensor]:
    """Split one class's pixels into instances (PVNet's multi-instance case).

    First the centres: vote with ``center_field`` (2, H, W), take the centre with
    the most votes, set aside the pixels that vote for it, and repeat while at
    least ``min_pixels`` pixels vote for a new centre. Then every pixel goes to
    the nearest of the centres it votes for (a ray can pass one object's centre
    on its way to another's), or to the nearest centre when it votes for none
    (pixels right at a centre).

    Args:
        mask: (H, W) bool, the class's pixels.
        center_field: (2, H, W) the vectors towards the centre.
        inlier_threshold: the cosine above which a pixel votes for a centre.
        num_hypotheses: hypotheses per round of centre voting.
        min_pixels: the fewest pixels that make an instance.
        max_instances: the most instances.
        seed: the seed of the voting.

    Returns:
        (H, W) bool masks, most votes first.
    """
    device = center_field.device if isinstance(center_field, torch.Tensor) else torch.device("cpu")
    field = _as_tensor(center_field, torch.float32, device)[None]  # (1, 2, H, W)
    full = _as_tensor(mask, torch.bool, device)
    H, W = full.shape
    ys, xs = torch.nonzero(full, as_tuple=True)
    if xs.numel() < min_pixels:
        return []
    pix = torch.stack([xs, ys], 1).to(torch.float32)
    d = field[0][:, ys, xs].T
    d = d / d.norm(dim=1, keepdim=True).clamp_min(1e-9)

    def votes_for(centre):
        to_c = centre[None] - pix
        return (to_c * d).sum(1) / to_c.norm(dim=1).clamp_min(1e-9) >= inlier_threshold

    remaining = full.clone()
    free = torch.ones(xs.numel(), dtype=torch.bool, device=device)
    centres = []
    for k in range(max_instances):
        if int(free.sum()) < min_pixels:
            break
        r = ransac_vote(remaining, field, num_hypotheses, inlier_threshold, seed=seed + k, max_rounds=4)
        centre = r.winner[0]
        if not torch.isfinite(centre).all():
            break
        inl = votes_for(centre) & free
        if int(inl.sum()) < min_pixels:
            break
        centres.append(centre)
        free &= ~inl
        remaining[ys[inl], xs[inl]] = False
    if not centres:
        return []
    C = torch.stack(centres)  # (M, 2)
    dist = (pix[:, None, :] - C[None]).norm(dim=-1)  # (P, M)
    voting = torch.stack([votes_for(c) for c in centres], 1)  # (P, M)
    owner = torch.where(voting.any(1), torch.where(voting, dist, torch.full_like(dist, float("inf"))).argmin(1),
                        dist.argmin(1))
    out = []
    for m in range(len(centres)):
        sel = owner == m
        if int(sel.sum()) == 0:
            continue
        mk = torch.zeros((H, W), dtype=torch.bool, device=device)
        mk[ys[sel], xs[sel]] = True
        out.append(mk)
    return out
