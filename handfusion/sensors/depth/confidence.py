"""The depth estimate's confidence: per-joint features of the votes and of the agreement of each
voted joint with the observed depth at its pixel.

:func:`confidence_features` gives the ``(21, N_FEATURES)`` features; the estimator's calibration
(fitted by ``confidence_fit``) maps them through a logistic function to ``P(error < CORRECT_MM)``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ... import conventions as cv
from ...camera import CameraIntrinsics

#: Joint error (mm) below which the confidence is calibrated to say "right".
CORRECT_MM = 20.0
N_FEATURES = 13 + cv.N_HD_JOINTS


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.clip(x, -40.0, 40.0)))


def _observed_depth(depth_mm: np.ndarray, intrinsics: CameraIntrinsics, joints: np.ndarray, radius: int = 2):
    """``(21,)`` median valid depth (mm) in a ``(2 r + 1)^2`` window at each joint's pixel, NaN if none;
    and ``(21,)`` whether the joint projects inside the image (one compiled pass; the numpy form's
    values, bit for bit)."""
    p = np.ascontiguousarray(joints, np.float64)
    obs = np.empty(len(p))
    inside = np.empty(len(p), np.bool_)
    i = intrinsics
    _observed_kernel(np.asarray(depth_mm), p, float(i.fx), float(i.fy), float(i.cx), float(i.cy), radius, obs, inside)
    return obs, inside


@njit(cache=True)
def _observed_kernel(depth, p, fx, fy, cx, cy, radius, obs, inside):
    h, w = depth.shape
    vals = np.empty((2 * radius + 1) ** 2)
    for j in range(p.shape[0]):
        z = p[j, 2]
        inv = 1.0 / z if z > 0 else np.nan
        u = np.floor(fx * p[j, 0] * inv + cx + 0.5)  # as CameraIntrinsics.project, then the nearest pixel
        v = np.floor(fy * p[j, 1] * inv + cy + 0.5)
        inside[j] = u >= 0 and u < w and v >= 0 and v < h
        n = 0
        if inside[j]:
            for r in range(int(v) - radius, int(v) + radius + 1):
                for c in range(int(u) - radius, int(u) + radius + 1):
                    if 0 <= r < h and 0 <= c < w:
                        d = float(depth[r, c])
                        if d > 0:
                            vals[n] = d
                            n += 1
        if n == 0:
            obs[j] = np.nan
        else:
            s = np.sort(vals[:n])
            obs[j] = (s[(n - 1) // 2] + s[n // 2]) / 2.0


def _observed_depth_reference(depth_mm: np.ndarray, intrinsics: CameraIntrinsics, joints: np.ndarray, radius: int = 2):
    """:func:`_observed_depth` in numpy (what the tests hold it to)."""
    uv = intrinsics.project(joints)
    h, w = depth_mm.shape
    with np.errstate(invalid="ignore"):
        u = np.floor(uv[:, 0] + 0.5)
        v = np.floor(uv[:, 1] + 0.5)
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    step = np.arange(-radius, radius + 1)
    rows = np.where(inside, v, -h).astype(np.intp)[:, None] + step  # (21, 2r+1); outside joints: no rows
    cols = np.where(inside, u, -w).astype(np.intp)[:, None] + step
    window = depth_mm[np.clip(rows, 0, h - 1)[:, :, None], np.clip(cols, 0, w - 1)[:, None, :]].astype(float)
    in_image = ((rows >= 0) & (rows < h))[:, :, None] & ((cols >= 0) & (cols < w))[:, None, :]
    window[~in_image | (window <= 0)] = np.nan
    return _row_nanmedian(window.reshape(len(joints), -1)), inside


def _row_nanmedian(x: np.ndarray) -> np.ndarray:
    """``np.nanmedian(x, axis=1)`` of a small ``(N, M)`` array, NaN for an all-NaN row (without its
    warning, and without the masked-array path numpy takes for small arrays, ten times slower)."""
    s = np.sort(x, axis=1)  # NaN sorts last
    n = np.count_nonzero(~np.isnan(x), axis=1)
    rows = np.arange(len(x))
    out = (s[rows, np.maximum((n - 1) // 2, 0)] + s[rows, n // 2]) / 2.0
    out[n == 0] = np.nan
    return out


def _finite(x: np.ndarray, nan: float = 0.0) -> np.ndarray:
    """``np.nan_to_num(x, nan=nan)``, without its cost where ``x`` is finite already (nearly always)."""
    return x if np.isfinite(x).all() else np.nan_to_num(x, nan=nan)


def confidence_features(vote, hm2, hm3, joints, crop_half_mm: float, centre, depth_mm, intrinsics) -> np.ndarray:
    """``(21, N_FEATURES)`` per-joint features of the votes and of the depth agreement."""
    j = cv.N_HD_JOINTS
    obs, inside = _observed_depth(depth_mm, intrinsics, joints)
    delta = joints[:, 2] - obs  # > 0: behind the seen surface (hidden or inside the finger)
    has_obs = np.isfinite(delta)
    delta = np.where(has_obs, delta, 0.0)
    in_cube = np.all(np.abs(joints - centre) <= crop_half_mm, axis=1)
    support = _finite(vote.support)
    log_density = np.log1p(_finite(vote.density))
    f = np.stack(
        [
            support,
            log_density,
            np.log1p(_finite(vote.total)),
            _finite(vote.spread, nan=40.0) / 40.0,
            np.clip(hm2.reshape(j, -1).max(1), 0.0, 1.5),
            np.clip(hm3.reshape(j, -1).max(1), 0.0, 1.5),
            np.clip(delta, -60.0, 60.0) / 30.0,
            np.minimum(np.abs(delta), 60.0) / 30.0,
            np.clip(-delta - 10.0, 0.0, 60.0) / 30.0,  # floating in front of the surface
            has_obs.astype(float),
            (inside & in_cube).astype(float),
            np.full(j, support.mean()),
            np.full(j, log_density.mean()),
        ],
        axis=1,
    )
    return np.concatenate([f, np.eye(j)], axis=1)
