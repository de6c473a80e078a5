"""Small rotation and time-series helpers shared by the IMU estimator (radians, seconds)."""

from __future__ import annotations

import numpy as np

from ...hand.rotations import matrix_from_rotvec, rotvec_from_matrix


def transpose(r) -> np.ndarray:
    """``(..., 3, 3)`` the transposes (inverses of rotations)."""
    return np.swapaxes(r, -1, -2)


def rotation_angle(a, b=None) -> np.ndarray:
    """``(...,)`` rad: the angle of ``a`` (or of ``a^T b`` when ``b`` is given)."""
    rel = np.asarray(a, float) if b is None else transpose(a) @ np.asarray(b, float)
    return np.linalg.norm(rotvec_from_matrix(rel), axis=-1)


def relative_step_rotations(gyro, dt) -> np.ndarray:
    """``(n, 3, 3)`` per-step body rotations ``exp(w_k dt_k)``; ``gyro (n, 3)`` rad/s, ``dt (n,)`` s."""
    return matrix_from_rotvec(np.asarray(gyro, float) * np.asarray(dt, float)[:, None])


def _mul33(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(n, 3, 3)`` products ``a @ b`` written out (stacked 3x3 matmul is several times slower)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    for i in range(3):
        for j in range(3):
            out[:, i, j] = a[:, i, 0] * b[:, 0, j] + a[:, i, 1] * b[:, 1, j] + a[:, i, 2] * b[:, 2, j]
    return out


def prefix_products(steps) -> np.ndarray:
    """``(n + 1, 3, 3)``: ``P_0 = I``, ``P_{k+1} = P_k @ steps_k`` (Hillis-Steele scan, log2 n rounds)."""
    p = np.array(steps, float)
    shift = 1
    while shift < len(p):
        p[shift:] = _mul33(p[:-shift], p[shift:])  # the right side is evaluated before the write
        shift *= 2
    return np.concatenate([np.eye(3)[None], p], axis=0)


def slerp_at(timestamps, rotations, query) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Geodesic interpolation of ``rotations (n, 3, 3)`` at ``timestamps (n,)`` to ``query (m,)``.

    Returns ``(m, 3, 3)`` rotations (the nearest end sample outside the span), and the ``(m,)``
    indices ``i`` of the left and ``j`` of the right neighbour (``i == j`` at or beyond an end).
    Needs ``n >= 1``.
    """
    t = np.asarray(timestamps, float)
    q = np.asarray(query, float)
    r = np.asarray(rotations, float)
    n = len(t)
    if n == 1:
        zero = np.zeros(len(q), int)
        return np.broadcast_to(r[0], (len(q), 3, 3)).copy(), zero, zero
    j = np.clip(np.searchsorted(t, q, side="left"), 0, n - 1)
    i = np.clip(j - 1, 0, n - 1)
    exact = t[j] == q
    before = q <= t[0]
    i = np.where(exact | before, j, i)
    after = q > t[-1]
    i = np.where(after, n - 1, i)
    j = np.where(after, n - 1, j)
    span = t[j] - t[i]
    alpha = np.where(span > 0, (q - t[i]) / np.where(span > 0, span, 1.0), 0.0)
    step = rotvec_from_matrix(transpose(r[i]) @ r[j])
    return r[i] @ matrix_from_rotvec(alpha[:, None] * step), i, j


def runs(mask) -> list[tuple[int, int]]:
    """``[(start, stop), ...]``: the half-open index ranges where boolean ``mask (n,)`` is True."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def describe_runs(timestamps, mask, limit: int = 3) -> str:
    """``"3.00-4.49 s, 10.00-12.00 s"``: the time spans where ``mask`` is True (the first ``limit``)."""
    t = np.asarray(timestamps, float)
    spans = runs(mask)
    text = ", ".join(f"{t[a]:.2f}-{t[b - 1]:.2f} s" for a, b in spans[:limit])
    return text + (f" and {len(spans) - limit} more" if len(spans) > limit else "")
