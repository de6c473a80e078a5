"""Dense voting (Wan et al.): every valid pixel votes for every joint; weighted mean shift finds the mode.

A pixel at ``p`` votes ``p + v * r * (1 - hm3)`` (``v`` the unit offset vector, ``hm3`` the 3D heat
map, ``r`` the offset radius) with weight ``(hm2 + 1) * hm3``, masked to valid depth.  The mode
is found by mean shift from the ``n_start`` heaviest votes, with the kernel ``max(0, 1 - d^2/h^2)``
(bandwidth ``h``, mm): votes further than ``h`` from the estimate have no pull at all, so a tight
cluster is recovered exactly whatever lies beyond.  The start whose mode has the largest kernel
density wins.  Shapes are joint-first: ``J`` joints, ``N`` voting pixels, mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True)
class VoteResult:
    """The modes and how they were supported.

    Attributes:
        joints: ``(J, 3)`` mm, the mode per joint.
        density: ``(J,)`` kernel-weighted vote weight at the mode.
        total: ``(J,)`` the sum of all vote weights.
        spread: ``(J,)`` mm, kernel-weighted RMS distance of the supporting votes to the mode.
        support: ``(J,)`` weight within the bandwidth of the mode / total weight.
    """

    joints: np.ndarray
    density: np.ndarray
    total: np.ndarray
    spread: np.ndarray
    support: np.ndarray


def pixel_votes(hm2, hm3, vectors, points, valid, radius_mm: float = 80.0):
    """Votes ``(J, N, 3)`` mm and weights ``(J, N)`` from maps ``hm2, hm3 (J, s, s)``,
    ``vectors (J, 3, s, s)``, ``points (s, s, 3)`` mm and ``valid (s, s)``."""
    idx = np.flatnonzero(np.asarray(valid).reshape(-1))
    j = hm3.shape[0]
    p = np.asarray(points, np.float32).reshape(-1, 3)[idx]
    h3 = np.clip(hm3.reshape(j, -1)[:, idx], 0.0, 1.0)
    h2 = np.clip(hm2.reshape(j, -1)[:, idx], 0.0, 1.0)
    v = vectors.reshape(j, 3, -1)[:, :, idx].transpose(0, 2, 1)
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-6)
    votes = p[None] + v * (radius_mm * (1.0 - h3))[..., None]
    return votes.astype(np.float32), ((h2 + 1.0) * h3).astype(np.float32)


def mean_shift(
    votes, weights, n_start: int = 5, iterations: int = 10, bandwidth_mm: float = 40.0, max_votes: int | None = 256
) -> VoteResult:
    """Weighted mean shift of ``votes (J, N, 3)`` with ``weights (J, N)`` (see the module docstring).

    ``max_votes``: only each joint's heaviest votes take part (they carry nearly all the weight;
    None: all).  Joints without weight get the plain mean of their votes (NaN without votes) and
    zero density.
    """
    votes = np.asarray(votes, np.float32)
    w = np.clip(np.asarray(weights, np.float32), 0.0, None)
    j, n = w.shape
    total = w.sum(1, dtype=np.float64)
    if n == 0:
        return _no_votes(j, total)
    if max_votes is not None and n > max_votes:
        keep = _heaviest(w, max_votes)
        votes = np.take_along_axis(votes, keep[..., None], axis=1)
        w = np.take_along_axis(w, keep, axis=1)
        n = max_votes
    return _modes(votes, w, total, n_start, iterations, bandwidth_mm)


def dense_vote(
    hm2,
    hm3,
    vectors,
    points,
    valid,
    radius_mm: float = 80.0,
    n_start: int = 5,
    iterations: int = 10,
    bandwidth_mm: float = 40.0,
    max_votes: int | None = 256,
) -> VoteResult:
    """``mean_shift(*pixel_votes(hm2, hm3, vectors, points, valid, radius_mm), n_start, iterations,
    bandwidth_mm, max_votes)``, bit for bit, with the votes formed only for each joint's
    ``max_votes`` heaviest pixels (the weights do not depend on the vectors): what the estimator runs."""
    idx = np.flatnonzero(np.asarray(valid).reshape(-1))
    j = hm3.shape[0]
    h3 = np.clip(hm3.reshape(j, -1)[:, idx], 0.0, 1.0)
    h2 = np.clip(hm2.reshape(j, -1)[:, idx], 0.0, 1.0)
    w = np.clip(((h2 + 1.0) * h3).astype(np.float32), 0.0, None)
    n = w.shape[1]
    total = w.sum(1, dtype=np.float64)
    if n == 0:
        return _no_votes(j, total)
    if max_votes is not None and n > max_votes:
        keep = _heaviest(w, max_votes)
        w = np.take_along_axis(w, keep, axis=1)
        votes = np.empty((j, max_votes, 3), np.float32)  # as take_along_axis lays them out
    else:
        keep = np.broadcast_to(np.arange(n), (j, n))
        # Pixel-major in memory, as pixel_votes' arithmetic leaves them: numpy's sums over a
        # vote's coordinates (the spread, the support) follow the layout.
        votes = np.empty((n, j, 3), np.float32).transpose(1, 0, 2)
    _votes_kernel(
        np.ascontiguousarray(np.asarray(points, np.float32).reshape(-1, 3)),
        np.ascontiguousarray(vectors.reshape(j, 3, -1), np.float32),
        np.ascontiguousarray(h3, np.float32),
        idx,
        np.ascontiguousarray(keep),
        np.float32(radius_mm),
        votes,
    )
    return _modes(votes, w, total, n_start, iterations, bandwidth_mm)


def _no_votes(j: int, total) -> VoteResult:
    """The result for ``j`` joints without votes: NaN modes, zero density, the ``total (J,)`` weight."""
    nan = np.full(j, np.nan)
    return VoteResult(np.full((j, 3), np.nan), np.zeros(j), total, nan, np.zeros(j))


def _heaviest(w, max_votes: int) -> np.ndarray:
    """``(J, max_votes)`` the indices of each joint's heaviest votes of weights ``w (J, N)``."""
    return np.argpartition(-w, max_votes - 1, axis=1)[:, :max_votes]


def warm_up_voting(n_start: int) -> None:
    """Vote once with fewer pixels than ``max_votes`` and once with more (their votes are laid out
    apart, each its own compiled form), so that neither loads on a frame."""
    rng = np.random.default_rng(0)
    j, s = 21, 18
    maps = rng.random((j, s, s)).astype(np.float32)
    vec, points = rng.random((j, 3, s, s)).astype(np.float32), rng.random((s, s, 3)).astype(np.float32)
    for share in (0.02, 1.0):
        dense_vote(maps, maps, vec, points, rng.random((s, s)) < share, 1.0, n_start, 1)


def _modes(votes, w, total, n_start, iterations, bandwidth_mm) -> VoteResult:
    """:func:`mean_shift` from its votes ``(J, N, 3)`` float32 and weights ``(J, N)`` (non-negative,
    already cut to ``max_votes``) and the total weight ``(J,)`` of all votes."""
    j, n = w.shape
    k = min(n_start, n)
    start = np.argpartition(-w, k - 1, axis=1)[:, :k] if k < n else np.tile(np.arange(n), (j, 1))
    m = np.take_along_axis(votes, start[..., None], axis=1).astype(np.float64)  # (J, K, 3)
    h2 = float(bandwidth_mm * bandwidth_mm)
    m, dens = _shift_kernel(votes, w, m, iterations, h2)
    best = np.argmax(dens, axis=1)
    rows = np.arange(j)
    joints = m[rows, best].astype(np.float64)
    d2 = ((votes - joints[:, None, :].astype(np.float32)) ** 2).sum(-1)  # (J, N)
    kb = w * np.clip(1.0 - d2 / np.float32(h2), 0.0, None)
    density = kb.sum(1, dtype=np.float64)
    spread = np.sqrt((kb * d2).sum(1) / np.maximum(density, 1e-12))
    inside = (w * (d2 < h2)).sum(1)
    support = inside / np.maximum(total, 1e-12)
    empty = total <= 0
    if empty.any():
        joints[empty] = votes[empty].mean(1)
        spread[empty] = bandwidth_mm
    return VoteResult(joints, density, total, spread, support)


@njit(cache=True)
def _votes_kernel(p, vec, h3, idx, keep, radius, out):
    """Votes ``out (J, K, 3)`` float32 of the pixels ``keep (J, K)`` (into ``idx``, the valid pixels):
    :func:`pixel_votes`' float32 arithmetic in its order (the norm ``sqrt((x^2 + y^2) + z^2)``)."""
    n_j, n_k = keep.shape
    one = np.float32(1.0)
    eps = np.float32(1e-6)
    for jj in range(n_j):
        for kk in range(n_k):
            i = keep[jj, kk]
            pix = idx[i]
            vx, vy, vz = vec[jj, 0, pix], vec[jj, 1, pix], vec[jj, 2, pix]
            norm = np.sqrt((vx * vx + vy * vy) + vz * vz)
            if norm < eps:
                norm = eps
            s = radius * (one - h3[jj, i])
            out[jj, kk, 0] = p[pix, 0] + (vx / norm) * s
            out[jj, kk, 1] = p[pix, 1] + (vy / norm) * s
            out[jj, kk, 2] = p[pix, 2] + (vz / norm) * s


@njit(cache=True)
def _shift_kernel(votes, w, m, iterations, h2):
    """Mean shift of the starts ``m (J, K, 3)``; returns them and their densities ``(J, K)``."""
    n_j, n_k = m.shape[0], m.shape[1]
    n = votes.shape[1]
    out = m.copy()
    dens = np.zeros((n_j, n_k))
    vx, vy, vz, vw = np.empty(n), np.empty(n), np.empty(n), np.empty(n)  # one joint's votes, in float64
    for jj in range(n_j):
        for i in range(n):
            vx[i], vy[i], vz[i], vw[i] = votes[jj, i, 0], votes[jj, i, 1], votes[jj, i, 2], w[jj, i]
        for kk in range(n_k):
            x, y, z = float(out[jj, kk, 0]), float(out[jj, kk, 1]), float(out[jj, kk, 2])
            done = False
            for it in range(iterations + 1):
                sx = sy = sz = sw = 0.0
                for i in range(n):
                    dx = vx[i] - x
                    dy = vy[i] - y
                    dz = vz[i] - z
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 < h2:  # else 1 - d2 / h2 <= 0: no pull (the division spared)
                        q = 1.0 - d2 / h2
                        if q > 0.0:
                            k = vw[i] * q
                            sx += k * vx[i]
                            sy += k * vy[i]
                            sz += k * vz[i]
                            sw += k
                if it == iterations or done:
                    dens[jj, kk] = sw
                    break
                if sw > 0.0:
                    nx, ny, nz = sx / sw, sy / sw, sz / sw
                    done = (nx - x) ** 2 + (ny - y) ** 2 + (nz - z) ** 2 < 1e-8  # converged: one more pass for the density
                    x, y, z = nx, ny, nz
                else:
                    done = True
            out[jj, kk, 0], out[jj, kk, 1], out[jj, kk, 2] = x, y, z
    return out, dens


def mean_shift_loops(votes, weights, n_start: int = 5, iterations: int = 10, bandwidth_mm: float = 40.0) -> np.ndarray:
    """The same modes as :func:`mean_shift` in plain Python loops: ``(J, 3)`` (a benchmark baseline)."""
    votes = np.asarray(votes, float).tolist()
    w = np.clip(np.asarray(weights, float), 0.0, None).tolist()
    h2 = bandwidth_mm * bandwidth_mm
    out = []
    for vj, wj in zip(votes, w):
        order = sorted(range(len(wj)), key=lambda i: -wj[i])[:n_start]
        best, best_d = None, -1.0
        for s in order:
            m = list(vj[s])
            for _ in range(iterations + 1):
                sx = sy = sz = sw = 0.0
                for (x, y, z), wi in zip(vj, wj):
                    d2 = (x - m[0]) ** 2 + (y - m[1]) ** 2 + (z - m[2]) ** 2
                    k = wi * max(0.0, 1.0 - d2 / h2)
                    sx, sy, sz, sw = sx + k * x, sy + k * y, sz + k * z, sw + k
                if _ == iterations:
                    dens = sw
                elif sw > 0:
                    m = [sx / sw, sy / sw, sz / sw]
            if dens > best_d:
                best, best_d = m, dens
        out.append(best)
    return np.array(out)
