"""Poses from 2D keypoints: EPnP (OpenCV) and PVNet's uncertainty-driven PnP
(Sec. 3.2): EPnP on the four keypoints with the smallest covariance traces,
then Levenberg-Marquardt on the Mahalanobis reprojection error
``sum_k (x_k - mu_k)^T Sigma_k^-1 (x_k - mu_k)``. NumPy, SciPy and OpenCV only:
no Ceres.

Both return only a pose of an object in view (:func:`checked_pose`): keypoints
that fit no pose make Levenberg-Marquardt run off towards infinity (at
t = 1e27 m every point projects to one pixel, the least bad fit of points that
fit nothing), and EPnP can return the mirrored pose behind the camera; either
is a ``ValueError`` (no pose), never a pose whose ADD is 1e30 m."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.optimize import least_squares

from pvnet_data.geometry import project_points

__all__ = ["MIN_EXTENT_PX", "checked_pose", "epnp", "whitening", "uncertainty_pnp"]

#: The fewest pixels a pose may make its keypoints span in the image: a pose
#: that shrinks the object below this is a fit run off to infinity.
MIN_EXTENT_PX = 2.0


def _rt(rvec, tvec):
    return cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))[0], np.asarray(tvec, np.float64).reshape(3)


def checked_pose(R, t, points_3d, K, what: str = "PnP") -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` when it is a pose of an object in view: finite, every point of
    ``points_3d`` in front of the camera, and the points spanning at least
    :data:`MIN_EXTENT_PX` pixels; else a ``ValueError`` saying which."""
    X = np.asarray(points_3d, np.float64).reshape(-1, 3)
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        raise ValueError(f"{what} gave a pose that is not finite")
    depth = X @ R[2] + t[2]
    if np.any(depth <= 0):
        raise ValueError(f"{what} put the object behind the camera (depth {depth.min():.3g} m)")
    extent = float(np.linalg.norm(np.ptp(project_points(X, K, R, t), axis=0)))
    if not extent >= MIN_EXTENT_PX:
        raise ValueError(f"{what} ran off to {float(depth.mean()):.3g} m, where the object spans {extent:.2g} px: "
                         "the keypoints fit no pose")
    return R, t


def epnp(points_3d, points_2d, K) -> tuple[np.ndarray, np.ndarray]:
    """The pose by EPnP from at least four 3D-2D correspondences; rows with
    non-finite 2D points are left out.

    Returns:
        ``(R (3, 3), t (3,))``, a pose in view (:func:`checked_pose`; else
        ``ValueError``).
    """
    R, t = _epnp(points_3d, points_2d, K)
    return checked_pose(R, t, points_3d, K, "EPnP")


def _epnp(points_3d, points_2d, K) -> tuple[np.ndarray, np.ndarray]:
    """:func:`epnp` without the check of the pose (a start for refinement)."""
    X = np.asarray(points_3d, np.float64).reshape(-1, 3)
    x = np.asarray(points_2d, np.float64).reshape(-1, 2)
    ok = np.all(np.isfinite(x), axis=1)
    if ok.sum() < 4:
        raise ValueError(f"EPnP needs 4 finite keypoints, got {int(ok.sum())}")
    found, rvec, tvec = cv2.solvePnP(X[ok], x[ok], np.asarray(K, np.float64), None, flags=cv2.SOLVEPNP_EPNP)
    if not found:
        raise ValueError("EPnP found no pose")
    return _rt(rvec, tvec)


def whitening(cov: np.ndarray, rel_eps: float = 1e-6, abs_eps: float = 1e-6) -> np.ndarray:
    """Per keypoint, W with ``W^T W = (Sigma + eps I)^-1`` (N, 2, 2): a singular or
    tiny covariance is regularized, never inverted as is."""
    cov = np.asarray(cov, np.float64)
    out = np.zeros_like(cov)
    for k, S in enumerate(cov):
        S = 0.5 * (S + S.T)
        eps = rel_eps * max(np.trace(S), 0.0) + abs_eps
        w, V = np.linalg.eigh(S + eps * np.eye(2))
        w = np.maximum(w, eps)
        out[k] = (V / np.sqrt(w)).T  # rows: eigenvectors scaled by 1/sqrt(eigenvalue)
    return out


def uncertainty_pnp(points_3d, mean, cov, K, init: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` minimizing the Mahalanobis reprojection error of the keypoint
    distributions ``mean`` (N, 2), ``cov`` (N, 2, 2); keypoints with non-finite
    mean or covariance are left out.

    Args:
        points_3d: the (N, 3) object points.
        mean, cov: the keypoints' distributions, (N, 2) and (N, 2, 2).
        K: the (3, 3) intrinsics.
        init: a starting ``(R, t)``; default: EPnP on the four most certain keypoints.

    Returns:
        ``(R (3, 3), t (3,))``, a pose in view (:func:`checked_pose`; else
        ``ValueError``).
    """
    X = np.asarray(points_3d, np.float64).reshape(-1, 3)
    mu = np.asarray(mean, np.float64).reshape(-1, 2)
    cov = np.asarray(cov, np.float64).reshape(-1, 2, 2)
    ok = np.all(np.isfinite(mu), axis=1) & np.all(np.isfinite(cov.reshape(-1, 4)), axis=1)
    if ok.sum() < 4:
        raise ValueError(f"uncertainty PnP needs 4 keypoints with finite distributions, got {int(ok.sum())}")
    X, mu, cov = X[ok], mu[ok], cov[ok]
    K = np.asarray(K, np.float64)
    if init is None:
        best4 = np.argsort(np.trace(cov, axis1=1, axis2=2))[:4]
        try:
            R0, t0 = _epnp(X[best4], mu[best4], K)
        except (ValueError, cv2.error):
            R0, t0 = _epnp(X, mu, K)
        if (R0 @ X.mean(0) + t0)[2] <= 0:  # four points can give the mirrored solution
            R0, t0 = _epnp(X, mu, K)
    else:
        R0, t0 = init
    W = whitening(cov)

    def residuals(p):
        R, t = _rt(p[:3], p[3:])
        d = project_points(X, K, R, t) - mu
        return np.einsum("nij,nj->ni", W, d).ravel()

    p0 = np.concatenate([cv2.Rodrigues(R0)[0].ravel(), t0])
    method = "lm" if 2 * len(X) >= 6 else "trf"
    res = least_squares(residuals, p0, method=method, xtol=1e-10, ftol=1e-10, max_nfev=200)
    R, t = _rt(res.x[:3], res.x[3:])
    return checked_pose(R, t, X, K, "uncertainty PnP")
