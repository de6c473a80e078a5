"""H_G pose reconstruction from base joints and angles: supplement Eq. (1)–(3) and (5)–(6).

Per digit, the base phalange is its rest direction (from the hand frame of the base joints)
turned by the base joint's abduction and flexion; it lies in the digit's plane, whose normal
``n`` is the base joint's flexion axis.  Each next phalange's plane-parallel part is the previous
one Rodrigues-rotated about ``n`` by the merged flexion (Eq. 1); the digit's common
plane-perpendicular component is added (Eq. 2); the sum is normalised, scaled to the phalange
length and accumulated from the previous joint (Eq. 3).  The common perpendicular component is
the confidence-weighted mean of the phalanges' own (Eq. 5–6).

Exact (to rounding) for hands whose digits bend in one plane at rest, as the project's models do.
"""

from __future__ import annotations

import numpy as np

from .. import conventions as cv
from .angles import BLOCK_FRAMES, hand_frame_from_components, angles_from_joints
from .kinematics import check_dofs
from .model import HandModel, default_hand

_N_PALM = len(cv.PALM_JOINTS)


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _rodrigues(v, n, cos, sin):
    """Eq. (1) on component tuples: rotate ``v`` about unit ``n`` by the angle of (cos, sin)."""
    nxv = _cross(n, v)
    ndv = _dot(n, v) * (1.0 - cos)
    return tuple(vi * cos + ci * sin + ni * ndv for vi, ci, ni in zip(v, nxv, n))


def _palm_components(palm_joints: np.ndarray) -> np.ndarray:
    """Component-major ``(3, 21, n)`` array holding the palm joints (the rest is unused)."""
    n = palm_joints.shape[0]
    comps = np.zeros((3, cv.N_HD_JOINTS, n))
    comps[:, cv.PALM_JOINTS] = palm_joints.transpose(2, 1, 0)
    return comps


def _digit_planes(hand_rot: np.ndarray, flexion1: np.ndarray, abduction: np.ndarray, model: HandModel):
    """World direction of each base phalange and its digit's plane normal, as ``(3, 5, n)`` arrays.

    ``hand_rot (3, 3, n)``; ``flexion1`` and ``abduction`` are raw base-joint angles ``(5, n)``.
    """
    n = hand_rot.shape[-1]
    # Each digit's rest frame, G = hand_rot @ rest: one (3n, 3) @ (3, 3) product per digit.
    rows = hand_rot.transpose(2, 0, 1).reshape(3 * n, 3)
    rest = model.rest_rotations[cv.FINGER_PHALANGES[:, 0]]
    g = (rows[None] @ rest).reshape(len(cv.FINGERS), n, 3, 3)  # digit, frame, world row, local column
    cf, sf, ca, sa = np.cos(flexion1), np.sin(flexion1), np.cos(abduction), np.sin(abduction)
    u = model.chain_directions[:, 0]  # (5, 3) rest direction of the base phalange
    ux, uy, uz = (u[:, i, None] for i in range(3))
    # M = Rx(flexion) Rz(abduction); local bone = M u, local normal = M e_x.
    bone_local = (ca * ux - sa * uy, cf * sa * ux + cf * ca * uy - sf * uz, sf * sa * ux + sf * ca * uy + cf * uz)
    normal_local = (ca, cf * sa, sf * sa)
    to_world = lambda v: np.stack([g[..., i, 0] * v[0] + g[..., i, 1] * v[1] + g[..., i, 2] * v[2] for i in range(3)])  # noqa: E731
    return to_world(bone_local), to_world(normal_local)


def reconstruct_joints(palm_joints, dofs, phalange_lengths=None, perpendicular=None, model: HandModel | None = None) -> np.ndarray:
    """H_D joints ``(..., 21, 3)`` mm rebuilt from base joints and angles, Eq. (1)–(3).

    Args:
        palm_joints: ``(..., 6, 3)`` mm, the wrist and each digit's base joint
            (:data:`~handfusion.conventions.PALM_JOINTS` order), e.g. merged from depth and IMUs.
        dofs: ``(..., N_DOF)`` (with or without twists); only the digits' angles are read (rad).
        phalange_lengths: ``(..., 5, 3)`` mm; the model's if omitted (or measure them on the fly
            with :func:`phalange_lengths_from_joints`).
        perpendicular: ``(..., 5, 3)`` mm, each digit's common plane-perpendicular component
            (:func:`merge_perpendicular`); zero if omitted (an exactly planar digit).
        model: supplies the digits' rest directions and the DOF signs; default right hand.
    """
    model = default_hand() if model is None else model
    palm_joints = np.asarray(palm_joints, float)
    if palm_joints.ndim < 2 or palm_joints.shape[-2:] != (_N_PALM, 3):
        raise ValueError(f"palm_joints must have shape (..., {_N_PALM}, 3), got {palm_joints.shape}")
    dofs = check_dofs(dofs)
    lead = np.broadcast_shapes(palm_joints.shape[:-2], dofs.shape[:-1])
    palm = np.broadcast_to(palm_joints, lead + (_N_PALM, 3)).reshape(-1, _N_PALM, 3)
    n = palm.shape[0]
    raw = np.broadcast_to(dofs, lead + dofs.shape[-1:]).reshape(n, -1)[:, : cv.N_DOF] * model.dof_signs[: cv.N_DOF]
    lengths = model.phalange_lengths if phalange_lengths is None else np.asarray(phalange_lengths, float)
    lengths = np.broadcast_to(lengths, lead + (len(cv.FINGERS), 3)).reshape(n, len(cv.FINGERS), 3)
    if perpendicular is not None:
        perpendicular = np.broadcast_to(np.asarray(perpendicular, float), lead + (len(cv.FINGERS), 3)).reshape(n, len(cv.FINGERS), 3)
    out = np.empty((n, cv.N_HD_JOINTS, 3))
    for start in range(0, n, BLOCK_FRAMES):  # cache-sized blocks, each vectorised
        block = slice(start, start + BLOCK_FRAMES)
        perp = None if perpendicular is None else perpendicular[block]
        out[block] = _reconstruct_block(palm[block], raw[block], lengths[block], perp, model)
    return out.reshape(lead + (cv.N_HD_JOINTS, 3))


def _reconstruct_block(palm, raw, lengths, perpendicular, model: HandModel) -> np.ndarray:
    """``(n, 21, 3)`` joints from ``palm (n, 6, 3)``, raw angles ``(n, N_DOF)``, ``lengths (n, 5, 3)``."""
    n = palm.shape[0]
    lengths = lengths.transpose(1, 2, 0)
    hand_rot, _ = hand_frame_from_components(_palm_components(palm), model)
    flexion = raw[:, cv.FLEXION].transpose(1, 2, 0)  # (5, 3, n)
    bone, normal = _digit_planes(hand_rot, flexion[:, 0], raw[:, cv.ABDUCTION].T, model)
    perp = (0.0, 0.0, 0.0) if perpendicular is None else tuple(perpendicular[..., i].T for i in range(3))

    out = np.empty((3, cv.N_HD_JOINTS, n))
    out[:, cv.PALM_JOINTS] = palm.transpose(2, 1, 0)
    digits = out[:, 1:].reshape(3, len(cv.FINGERS), 4, n)  # a view: writes land in ``out``
    parallel = tuple(bone[i] * lengths[:, 0] for i in range(3))  # the base phalange lies in the plane
    for k in range(3):  # phalanges along the chain, all digits and frames at once
        if k:
            parallel = _rodrigues(parallel, normal, np.cos(flexion[:, k]), np.sin(flexion[:, k]))
        v = tuple(p + q for p, q in zip(parallel, perp))  # Eq. (2)
        scale = lengths[:, k] / np.sqrt(_dot(v, v))  # Eq. (3)
        for i in range(3):
            digits[i, :, k + 1] = digits[i, :, k] + v[i] * scale
    return out.transpose(2, 1, 0)


def phalange_lengths_from_joints(joints) -> np.ndarray:
    """``(..., 5, 3)`` mm: each digit's phalange lengths measured on H_D joints ``(..., 21, 3)``."""
    chain = np.asarray(joints, float)[..., cv.FINGER_CHAINS, :]
    return np.linalg.norm(np.diff(chain, axis=-2), axis=-1)


def perpendicular_components(joints, model: HandModel | None = None, angles=None) -> np.ndarray:
    """``(..., 5, 3, 3)`` mm: each phalange vector's component along its digit's plane normal.

    The plane is the fixed-plane one of these joints (hand frame and base-joint angles);
    ``angles (..., N_DOF)``: their fixed-plane angles if already computed.
    """
    model = default_hand() if model is None else model
    joints = np.asarray(joints, float)
    lead = joints.shape[:-2]
    flat = joints.reshape(-1, cv.N_HD_JOINTS, 3)
    if angles is None:
        angles = angles_from_joints(flat, "fixed", model)
    raw = np.asarray(angles, float).reshape(-1, np.shape(angles)[-1])[:, : cv.N_DOF] * model.dof_signs[: cv.N_DOF]
    hand_rot, _ = hand_frame_from_components(np.ascontiguousarray(flat.transpose(2, 1, 0)), model)
    _, normal = _digit_planes(hand_rot, raw[:, cv.FLEXION[:, 0]].T, raw[:, cv.ABDUCTION].T, model)
    normal = np.stack(normal, axis=-1).transpose(1, 0, 2)  # (n, 5, 3)
    bones = np.diff(flat[:, cv.FINGER_CHAINS], axis=-2)  # (n, 5, 3, 3)
    along = np.sum(bones * normal[:, :, None, :], axis=-1, keepdims=True)
    return (along * normal[:, :, None, :]).reshape(lead + (len(cv.FINGERS), 3, 3))


def merge_perpendicular(components, confidences) -> np.ndarray:
    """Eq. (5)–(6): ``(..., 5, 3)`` confidence-weighted mean of ``(..., 5, 3, 3)`` components.

    ``confidences (..., 5, 3)`` in [0, 1] per phalange; a digit whose confidences sum to zero
    gets a zero component (a planar digit).
    """
    components = np.asarray(components, float)
    alpha = np.asarray(confidences, float)
    total = alpha.sum(axis=-1, keepdims=True)  # K, Eq. (5)
    weights = np.divide(alpha, total, out=np.zeros(np.broadcast_shapes(alpha.shape, total.shape)), where=total > 0)
    return np.sum(weights[..., None] * components, axis=-2)
