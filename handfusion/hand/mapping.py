"""Mapping between the depth layout H_D (21 joints) and the glove model H_G (sphere centres), §3.

H_G is a superset of H_D: the centres with an H_D counterpart are retained
(:data:`~handfusion.conventions.HD_TO_HG`), the others are discarded.  The palm centre, which the
paper's H_D layout carries and H_G lacks, is estimated by Eq. (4) from H_G's palm centres; in
this project's 21-joint layout the wrist takes that slot and maps to ``palm_back``, so Eq. (4)
serves any consumer that needs the middle of the palm (e.g. a crop centre).
"""

from __future__ import annotations

import numpy as np

from .. import conventions as cv
from .model import HandModel, default_hand


def hd_from_hg(centres, model: HandModel | None = None) -> np.ndarray:
    """``(..., 21, 3)`` H_D joints from H_G centres ``(..., n, 3)`` (mm): the retained centres."""
    model = default_hand() if model is None else model
    return np.asarray(centres, float)[..., model.hd_centre_index, :]


def hg_from_hd(joints, model: HandModel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """H_G centres from H_D joints ``(..., 21, 3)`` mm.

    Returns ``(..., n, 3)`` centres with NaN at the discarded ones, and the ``(n,)`` boolean mask
    of retained centres.
    """
    model = default_hand() if model is None else model
    joints = np.asarray(joints, float)
    if joints.ndim < 2 or joints.shape[-2:] != (cv.N_HD_JOINTS, 3):
        raise ValueError(f"joints must have shape (..., {cv.N_HD_JOINTS}, 3), got {joints.shape}")
    n = len(model.centre_names)
    centres = np.full(joints.shape[:-2] + (n, 3), np.nan)
    centres[..., model.hd_centre_index, :] = joints
    retained = np.zeros(n, bool)
    retained[model.hd_centre_index] = True
    return centres, retained


_EQ4_XY = ("palm_pinky", "palm_index", "palm_left", "palm_right")
_EQ4_Z = ("pinky_base", "index_base")


def palm_centre(centres, hand_rotation, hand_origin, model: HandModel | None = None) -> np.ndarray:
    """Eq. (4): ``(..., 3)`` mm, the middle of the palm from H_G centres ``(..., n, 3)``.

    x and y are the mean of ``palm_pinky, palm_index, palm_left, palm_right``; z the mean of
    ``pinky_base`` and ``index_base`` — coordinates in the hand frame (``hand_rotation
    (..., 3, 3)``, ``hand_origin (..., 3)`` mm, e.g. from forward kinematics), so the estimate
    moves with the hand.
    """
    model = default_hand() if model is None else model
    index = {name: i for i, name in enumerate(model.centre_names)}
    centres = np.asarray(centres, float)
    rot = np.asarray(hand_rotation, float)
    origin = np.asarray(hand_origin, float)
    local = ((centres - origin[..., None, :])[..., None, :] @ rot[..., None, :, :])[..., 0, :]  # R^T (c - o)
    xy = local[..., [index[c] for c in _EQ4_XY], :2].mean(axis=-2)
    z = local[..., [index[c] for c in _EQ4_Z], 2].mean(axis=-1)
    centre_local = np.concatenate([xy, z[..., None]], axis=-1)
    return (rot @ centre_local[..., None])[..., 0] + origin
