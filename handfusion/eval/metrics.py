"""Pose-accuracy metrics: joint errors, MPJPE (absolute, root-relative, Procrustes), PCK, AUROC,
and per-DOF angle error statistics in the supplement's Table 1–2 layout.

Joints are ``(..., 21, 3)`` mm (any leading shape), angles rad.  NaN marks a missing value
(a method with no output at a tick) and is left out of every statistic; an infinite joint
error (a frame where no hand was found) counts as a miss in PCK and is left out of MPJPE.
"""

from __future__ import annotations

import warnings
from types import MappingProxyType

import numpy as np

from .. import conventions as cv
from .angle_table import FLEXION_DOFS, FLEXION_LABELS, SUPPLEMENT_JOINTS

MPJPE_MODES = ("absolute", "root_relative", "procrustes")
#: The joints the supplement's Table 2 (and Fig. 3) reports: the same five as Table 1.
TABLE2_JOINTS = SUPPLEMENT_JOINTS
#: Label of each digit's base-joint abduction DOF, in :data:`conventions.ABDUCTION` order.
ABDUCTION_LABELS: tuple[str, ...] = tuple(f"{f.capitalize()} Abduction" for f in cv.FINGERS)
#: Every labelled articulation DOF: the 15 flexions, then the 5 abductions.
ANGLE_LABELS: tuple[str, ...] = FLEXION_LABELS + ABDUCTION_LABELS

# Column of each DOF-table index inside a (..., 20) ARTICULATION array (-1: not articulation).
_ARTICULATION_COLUMN = np.full(cv.N_DOF_WITH_TWIST, -1)
_ARTICULATION_COLUMN[cv.ARTICULATION] = np.arange(len(cv.ARTICULATION))
#: Column of each label of :data:`ANGLE_LABELS` in a ``(..., 20)`` ARTICULATION array.
ANGLE_COLUMNS: MappingProxyType = MappingProxyType(
    {
        label: int(_ARTICULATION_COLUMN[dof])
        for label, dof in zip(ANGLE_LABELS, np.concatenate([FLEXION_DOFS, cv.ABDUCTION]), strict=True)
    }
)
assert min(ANGLE_COLUMNS.values()) >= 0  # every label is an articulation DOF

# --------------------------------------------------------------------------- joint positions


def joint_errors(pred, truth) -> np.ndarray:
    """``(..., J)`` mm Euclidean distance per joint of ``(..., J, 3)`` arrays; NaN where either is NaN."""
    pred, truth = np.broadcast_arrays(np.asarray(pred, float), np.asarray(truth, float))
    if pred.ndim < 3 or len(pred) <= _BLOCK_FRAMES:
        return np.linalg.norm(pred - truth, axis=-1)
    # A block of frames at a time: the difference and its square are three times the errors' size
    # each, for every frame at once; each joint's distance is its own.
    out = np.empty(pred.shape[:-1])
    for i in range(0, len(pred), _BLOCK_FRAMES):
        out[i : i + _BLOCK_FRAMES] = np.linalg.norm(pred[i : i + _BLOCK_FRAMES] - truth[i : i + _BLOCK_FRAMES], axis=-1)
    return out


def root_relative(joints, root: int = cv.WRIST) -> np.ndarray:
    """``(..., J, 3)`` joints minus their ``root`` joint (mm): removes the global translation."""
    joints = np.asarray(joints, float)
    return joints - joints[..., root : root + 1, :]


def procrustes_align(pred, truth, scale: bool = True) -> np.ndarray:
    """``pred (..., J, 3)`` moved onto ``truth`` by the least-squares similarity (Umeyama 1991).

    Per frame: rotation (a proper one, det +1), translation and, if ``scale``, a uniform scale.
    Frames where either array has a NaN come back all NaN.
    """
    pred = np.asarray(pred, float)
    truth = np.asarray(truth, float)
    pred, truth = np.broadcast_arrays(pred, truth)
    bad = np.isnan(pred).any(axis=(-2, -1)) | np.isnan(truth).any(axis=(-2, -1))
    # Zeros stand in for broken frames so the batched SVD never sees a NaN.
    x = np.where(bad[..., None, None], 0.0, pred)
    y = np.where(bad[..., None, None], 0.0, truth)
    mu_x, mu_y = x.mean(axis=-2, keepdims=True), y.mean(axis=-2, keepdims=True)
    xc, yc = x - mu_x, y - mu_y
    cov = np.swapaxes(yc, -1, -2) @ xc / x.shape[-2]  # (..., 3, 3) Σ_yx
    u, d, vt = np.linalg.svd(cov)
    # Flip the weakest axis when the best orthogonal map is a reflection.
    sign = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    sign = np.where(sign == 0.0, 1.0, sign)
    s = np.ones(d.shape)
    s[..., -1] = sign
    rot = (u * s[..., None, :]) @ vt
    if scale:
        var_x = (xc**2).sum(axis=(-2, -1)) / x.shape[-2]
        trace = (d * s).sum(axis=-1)
        c = np.divide(trace, var_x, out=np.ones_like(trace), where=var_x > 0.0)
    else:
        c = np.ones(bad.shape)
    aligned = c[..., None, None] * (xc @ np.swapaxes(rot, -1, -2)) + mu_y
    return np.where(bad[..., None, None], np.nan, aligned)


#: Frames :func:`mpjpe` takes at a time.
_BLOCK_FRAMES = 512


def _frame_errors(pred, truth, mode: str) -> np.ndarray:
    """``(n, J)`` mm joint errors of ``(n, J, 3)`` frames under an :func:`mpjpe` ``mode``."""
    if mode == "root_relative":
        return joint_errors(root_relative(pred), root_relative(truth))
    if mode == "procrustes":
        return joint_errors(procrustes_align(pred, truth), truth)
    return joint_errors(pred, truth)


def _finite_mean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else float("nan")


def mpjpe(pred, truth, mode: str = "absolute") -> float:
    """Mean per-joint position error (mm) over all finite joint errors; NaN if there are none.

    ``mode``: ``"absolute"`` (camera frame), ``"root_relative"`` (both wrist-centred) or
    ``"procrustes"`` (``pred`` similarity-aligned to ``truth`` per frame, PA-MPJPE).
    """
    if mode not in MPJPE_MODES:
        raise ValueError(f"mpjpe mode must be one of {', '.join(MPJPE_MODES)}, got {mode!r}")
    # A block of frames at a time: the temporaries (a dozen arrays of the joints' size for the
    # alignment) stay small for any number of frames; each frame's error is its own.
    pred, truth = np.broadcast_arrays(np.asarray(pred, float), np.asarray(truth, float))
    p, t = pred.reshape((-1,) + pred.shape[-2:]), truth.reshape((-1,) + truth.shape[-2:])
    errors = np.concatenate(
        [_frame_errors(p[i : i + _BLOCK_FRAMES], t[i : i + _BLOCK_FRAMES], mode) for i in range(0, max(len(p), 1), _BLOCK_FRAMES)]
    )
    return _finite_mean(errors)


# --------------------------------------------------------------------------- PCK and AUROC


def pck_curve(errors, thresholds_mm=None) -> np.ndarray:
    """``(T,)`` fraction of joint errors (mm, any shape) at or below each threshold.

    NaN errors (no output) are left out; infinite ones (no hand found) count as misses.
    All NaN if no error is left.  Default thresholds: 0, 1, ..., 50 mm.
    """
    t = np.linspace(0.0, 50.0, 51) if thresholds_mm is None else np.asarray(thresholds_mm, float)
    e = np.asarray(errors, float).ravel()
    e = np.sort(e[~np.isnan(e)])
    if not e.size:
        return np.full(t.shape, np.nan)
    # The empirical CDF by sorted search: no (T, N) comparison table for a million errors.
    return np.searchsorted(e, t, side="right") / e.size


def pck(errors, threshold_mm: float) -> float:
    """Fraction of joint errors (mm) at or below ``threshold_mm`` (see :func:`pck_curve`)."""
    return float(pck_curve(errors, [threshold_mm])[0])


def pck_auc(errors, max_mm: float = 50.0, steps: int = 51) -> float:
    """Normalised area (in [0, 1]) under the PCK curve over ``steps`` thresholds 0..``max_mm``."""
    t = np.linspace(0.0, max_mm, steps)
    return float(np.trapezoid(pck_curve(errors, t), t) / max_mm)


def auroc(scores, positives) -> float:
    """Area under the ROC curve of ``scores`` for telling ``positives`` (bool) from the rest (ties averaged)."""
    from scipy.stats import rankdata

    s = np.asarray(scores, float)
    p = np.asarray(positives, bool)
    n_pos, n_neg = int(p.sum()), int((~p).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    r = rankdata(s)
    return float((r[p].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


# --------------------------------------------------------------------------- joint angles


def angle_error_stats(pred, truth) -> np.ndarray:
    """``(D, 3)`` mean (rad), median (rad) and variance (rad²) of ``|pred - truth|`` per DOF column.

    ``pred``, ``truth``: ``(..., D)`` rad; leading dims are pooled.  Each column uses the rows where
    both values are finite (variance with ddof 0); a column with none gets NaN statistics.
    """
    pred = np.asarray(pred, float)
    truth = np.asarray(truth, float)
    err = np.abs(pred - truth)
    err = np.where(np.isfinite(err), err, np.nan).reshape(-1, err.shape[-1])
    with warnings.catch_warnings():
        # An all-NaN column is expected (a method without that DOF) and gives NaN, as documented.
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.stack(
            [
                np.nanmean(err, axis=0),
                np.nanmedian(err, axis=0),
                np.nanvar(err, axis=0),
            ],
            axis=-1,
        )


def _articulation(dofs) -> np.ndarray:
    """``(..., 20)`` ARTICULATION columns of a ``(..., 20)`` or full ``(..., N_DOF[+twists])`` array."""
    dofs = np.asarray(dofs, float)
    if dofs.shape[-1] == len(cv.ARTICULATION):
        return dofs
    if dofs.shape[-1] in (cv.N_DOF, cv.N_DOF_WITH_TWIST):
        return dofs[..., cv.ARTICULATION]
    raise ValueError(
        f"angle arrays must end in {len(cv.ARTICULATION)} articulation DOFs or "
        f"{cv.N_DOF} / {cv.N_DOF_WITH_TWIST} DOFs, got shape {dofs.shape}"
    )


def angle_error_table(pred_dofs, truth_dofs) -> dict:
    """Absolute angle error statistics per labelled DOF (the supplement's Table 1–2 rows).

    ``pred_dofs``, ``truth_dofs``: ``(n, 20)`` ARTICULATION or ``(n, N_DOF)`` DOF arrays (rad).
    Returns ``{label: {"mean_rad", "median_rad", "var_rad2"}}`` for :data:`ANGLE_LABELS`.
    """
    stats = angle_error_stats(_articulation(pred_dofs), _articulation(truth_dofs))
    return {
        label: dict(
            zip(
                ("mean_rad", "median_rad", "var_rad2"),
                map(float, stats[column]),
                strict=True,
            )
        )
        for label, column in ANGLE_COLUMNS.items()
    }
