"""The per-frame fusion rules, batch-first and stateless.

* Articulation: each DOF is the inverse-variance mean of the depth-derived angle (fixed-plane
  method) and the glove's, each with its predicted error; a modality without an estimate has
  infinite variance.  The fused error follows, and with it the fused confidence.
* Global pose: the hand frame (rotation and wrist) from the depth joints' rigid palm and from the
  IMU arm chain, merged the same way (rotations on the geodesic between the two).
* Robustness: where two estimates disagree beyond their joint predicted error, the one being
  checked has its error inflated (:func:`gated_sigma`), so a contradiction is outvoted, not averaged.
* Joint confidences become DOF confidences through the phalange a DOF turns: a flexion is as
  confident as the less confident of its phalange's two joints.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .. import conventions as cv
from ..hand.rotations import matrix_from_rotvec, nearest_rotation, rotvec_from_matrix

#: Guards the merged sigma against a zero total weight.
_EPS = 1e-9


def dof_confidence_from_joints(joint_confidence) -> np.ndarray:
    """``(..., N_DOF)`` in [0, 1] from H_D joint confidences ``(..., 21)``.

    A digit DOF is as confident as the less confident joint of the phalange it turns (abduction:
    the base phalange); the global DOFs as the least confident palm joint; the wrist angles are 0
    (joints do not show them).
    """
    c = np.asarray(joint_confidence, float)
    chain = c[..., cv.FINGER_CHAINS]  # (..., 5, 4)
    phalange = np.minimum(chain[..., :-1], chain[..., 1:])  # (..., 5, 3)
    out = np.zeros(c.shape[:-1] + (cv.N_DOF,))
    out[..., cv.FLEXION] = phalange
    out[..., cv.ABDUCTION] = phalange[..., 0]
    palm = c[..., cv.PALM_JOINTS].min(axis=-1)
    out[..., cv.GLOBAL_TRANSLATION] = palm[..., None]
    out[..., cv.GLOBAL_ROTATION] = palm[..., None]
    return out


def sigma_from_confidence(confidence, nominal_sigma, floor: float = 0.05) -> np.ndarray:
    """Predicted error ``nominal_sigma / confidence``; infinite at confidence 0 (or below ``floor``)."""
    c = np.asarray(confidence, float)
    return np.where(c > floor, np.asarray(nominal_sigma, float) / np.maximum(c, floor), np.inf)


def inverse_variance_merge(values, sigmas, axis: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge estimates stacked on ``axis``: ``values``, ``sigmas`` (same shape; inf or NaN = none).

    Returns the merged value, its sigma (inf where no estimate) and each estimate's weight share
    (stacked like the input; all 0 where nothing was merged).  Where nothing is available the value is NaN.
    """
    v, s = np.asarray(values, float), np.asarray(sigmas, float)
    if v.shape != s.shape:
        v, s = np.broadcast_arrays(v, s)
    if axis != 0:
        v, s = np.moveaxis(v, axis, 0), np.moveaxis(s, axis, 0)
    k = v.shape[0]
    merged, sigma, share = np.empty(v.shape[1:]), np.empty(v.shape[1:]), np.empty(v.shape)
    # A compiled loop: a tracker tick merges three small stacks, where the overhead of numpy's
    # dozen calls outweighs the arithmetic.
    _merge_kernel(
        np.ascontiguousarray(v).reshape(k, -1),
        np.ascontiguousarray(s).reshape(k, -1),
        merged.reshape(-1),
        sigma.reshape(-1),
        share.reshape(k, -1),
    )
    return merged, sigma, (share if axis == 0 else np.moveaxis(share, 0, axis))


@njit(cache=True)
def _merge_kernel(v, s, merged, sigma, share):
    """:func:`inverse_variance_merge` of ``v, s (k, m)`` into ``merged, sigma (m,)``, ``share (k, m)``."""
    k, m = v.shape
    for j in range(m):
        total = 0.0
        for i in range(k):
            ok = np.isfinite(v[i, j]) and np.isfinite(s[i, j]) and s[i, j] > 0.0
            share[i, j] = 1.0 / (s[i, j] * s[i, j]) if ok else 0.0
            total += share[i, j]
        acc = 0.0
        for i in range(k):
            if total > 0.0:
                share[i, j] = share[i, j] / total
                if share[i, j] > 0.0:
                    acc += share[i, j] * v[i, j]
            else:
                share[i, j] = 0.0
        merged[j] = acc if total > 0.0 else np.nan
        sigma[j] = 1.0 / np.sqrt(max(total, _EPS)) if total > 0.0 else np.inf


def gated_sigma(sigma, residual, other_sigma, gate_sigmas: float) -> np.ndarray:
    """``sigma`` of an estimate that differs by ``residual`` from another estimate of error
    ``other_sigma`` (same shapes, broadcast), inflated where the two disagree beyond
    ``gate_sigmas`` joint sigmas: times ``|residual| / (gate_sigmas * sqrt(sigma^2 + other_sigma^2))``.

    Robust fusion: an estimate that contradicts the other pulls the merge no further the more it
    contradicts (its pull falls as ``1 / |residual|``), so a confident but wrong estimate (a finger
    the camera mistakes for an object's edge) is outvoted instead of averaged in.  Unchanged where
    either is missing (inf or NaN residual).
    """
    sigma = np.asarray(sigma, float)
    joint = np.sqrt(np.square(sigma) + np.square(np.asarray(other_sigma, float)))
    with np.errstate(invalid="ignore", divide="ignore"):
        factor = np.abs(np.asarray(residual, float)) / (gate_sigmas * joint)
    factor = np.where(np.isfinite(factor) & (factor > 1.0), factor, 1.0)
    return sigma * factor


def blend_rotations(r_a, r_b, share_b) -> np.ndarray:
    """``(..., 3, 3)``: ``r_a`` turned towards ``r_b`` by ``share_b`` in [0, 1] along the geodesic."""
    r_a = np.asarray(r_a, float)
    delta = rotvec_from_matrix(np.swapaxes(r_a, -1, -2) @ np.asarray(r_b, float))
    return r_a @ matrix_from_rotvec(delta * np.asarray(share_b, float)[..., None])


def palm_joints_in_frame(rotation, wrist_mm, base_joints_mm) -> np.ndarray:
    """``(..., 6, 3)`` mm: the wrist and the digits' base joints (``PALM_JOINTS`` order) of a hand
    frame ``rotation (..., 3, 3)``, ``wrist_mm (..., 3)``, with ``base_joints_mm (5, 3)`` in that frame."""
    rotation = np.asarray(rotation, float)
    wrist = np.asarray(wrist_mm, float)
    base = np.einsum("...ij,fj->...fi", rotation, np.asarray(base_joints_mm, float)) + wrist[..., None, :]
    return np.concatenate([wrist[..., None, :], base], axis=-2)


def _kabsch(obs, model, w):
    w = w / w.sum(axis=-1, keepdims=True)
    mu_o = np.sum(w[..., None] * obs, axis=-2)
    mu_m = np.einsum("...j,jk->...k", w, model)
    cov = np.einsum("...j,...ja,...jb->...ab", w, obs - mu_o[..., None, :], model - mu_m[..., None, :])
    rot = nearest_rotation(cov)
    return rot, mu_o - np.einsum("...ij,...j->...i", rot, mu_m)


def rigid_palm_fit(
    palm_joints, base_joints_mm, weights=None, robust_mm: float | None = 10.0, iterations: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hand frame that best carries the shape's palm onto observed palm joints (Kabsch).

    Args:
        palm_joints: ``(..., 6, 3)`` mm observed wrist and base joints (``PALM_JOINTS`` order).
        base_joints_mm: ``(5, 3)`` the shape's base joints in the hand frame (the wrist is its origin).
        weights: ``(..., 6)`` per joint (e.g. confidences); equal if None.
        robust_mm: Huber scale: joints with a larger residual are down-weighted over ``iterations``
            refits, so one misplaced joint (a wrist hidden by the sleeve) does not tilt the palm; None = plain.

    Returns rotation ``(..., 3, 3)``, wrist ``(..., 3)`` mm and the weighted RMS residual ``(...)`` mm.
    """
    obs = np.asarray(palm_joints, float)
    model = np.concatenate([np.zeros((1, 3)), np.asarray(base_joints_mm, float)], axis=0)  # (6, 3)
    w0 = np.ones(obs.shape[:-1]) if weights is None else np.maximum(np.asarray(weights, float), 1e-6)
    w = w0
    for _ in range(1 + (iterations if robust_mm else 0)):
        rot, wrist = _kabsch(obs, model, w)
        resid = np.linalg.norm(np.einsum("...ij,kj->...ki", rot, model) + wrist[..., None, :] - obs, axis=-1)
        if robust_mm:
            w = w0 * np.minimum(1.0, robust_mm / np.maximum(resid, 1e-9))
    wn = w0 / w0.sum(axis=-1, keepdims=True)
    return rot, wrist, np.sqrt(np.sum(wn * resid**2, axis=-1))


def wrist_given_rotation(
    palm_joints, base_joints_mm, rotation, weights=None, robust_mm: float = 10.0, iterations: int = 3
) -> np.ndarray:
    """``(..., 3)`` mm: the wrist that carries the shape's palm onto ``palm_joints (..., 6, 3)`` when the
    hand frame's ``rotation (..., 3, 3)`` is known (e.g. from the IMUs): a robust weighted mean of
    each joint's implied wrist, so the palm's poorly seen joints do not tilt anything."""
    obs = np.asarray(palm_joints, float)
    rotation = np.asarray(rotation, float)
    n_joints = obs.shape[-2]
    w0 = np.ones(n_joints) if weights is None else np.maximum(np.asarray(weights, float), 1e-6)
    lead = np.broadcast_shapes(obs.shape[:-2], rotation.shape[:-2], w0.shape[:-1])
    if lead:
        obs = np.broadcast_to(obs, lead + (n_joints, 3)).reshape(-1, n_joints, 3)
        rotation = np.broadcast_to(rotation, lead + (3, 3)).reshape(-1, 3, 3)
        w0 = np.broadcast_to(w0, lead + (n_joints,)).reshape(-1, n_joints)
    model = np.concatenate([np.zeros((1, 3)), np.asarray(base_joints_mm, float)], axis=0)
    out = np.empty(lead + (3,))
    # Compiled: for a tick's one palm, numpy's per-call overhead outweighs the arithmetic.
    _wrist_kernel(
        np.ascontiguousarray(obs).reshape(-1, n_joints, 3),
        np.ascontiguousarray(rotation).reshape(-1, 3, 3),
        np.ascontiguousarray(w0).reshape(-1, n_joints),
        model,
        float(robust_mm),
        int(iterations),
        out.reshape(-1, 3),
    )
    return out


@njit(cache=True)
def _wrist_kernel(obs, rotation, w0, model, robust_mm, iterations, out):
    n_joints = obs.shape[1]
    implied = np.empty((n_joints, 3))
    w = np.empty(n_joints)
    for f in range(obs.shape[0]):
        for j in range(n_joints):  # each joint's wrist: obs - R @ model_j
            for i in range(3):
                implied[j, i] = obs[f, j, i] - (
                    rotation[f, i, 0] * model[j, 0] + rotation[f, i, 1] * model[j, 1] + rotation[f, i, 2] * model[j, 2]
                )
            w[j] = w0[f, j]
        for _ in range(iterations + 1):
            total = 0.0
            for i in range(3):
                out[f, i] = 0.0
            for j in range(n_joints):
                total += w[j]
                for i in range(3):
                    out[f, i] += w[j] * implied[j, i]
            for i in range(3):
                out[f, i] /= total
            for j in range(n_joints):  # Huber weights about the mean
                d0, d1, d2 = implied[j, 0] - out[f, 0], implied[j, 1] - out[f, 1], implied[j, 2] - out[f, 2]
                resid = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                w[j] = w0[f, j] * min(1.0, robust_mm / max(resid, 1e-9))


def global_dofs(rotation, wrist_mm) -> np.ndarray:
    """``(..., 6)`` the global translation (mm) and rotation vector (rad) of a hand frame."""
    return np.concatenate([np.asarray(wrist_mm, float), rotvec_from_matrix(rotation)], axis=-1)
