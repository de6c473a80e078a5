"""The user's hand shape from confident depth frames: phalange lengths and knuckle layout.

Each confident frame measures every phalange whose two joints are confidently seen.  A depth
network's joints stray off the finger's plane, which only ever lengthens a phalange, so each
phalange is measured in its digit's plane (the fixed-plane frame): the part of the bone along
the plane's normal is noise and is removed (:func:`~handfusion.hand.reconstruction.perpendicular_components`).
The knuckles are measured in the hand frame.  Medians over frames make the estimate robust to
outlier frames.  The result updates the H_G model used by kinematics and reconstruction
(:meth:`~handfusion.hand.model.HandModel.with_shape`); its H_D joints map to H_G per §3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import conventions as cv
from ..hand.angles import hand_frame_from_joints
from ..hand.model import HandModel
from ..hand.reconstruction import perpendicular_components, phalange_lengths_from_joints

#: Joint confidence at or above which a depth frame's joint counts as a measurement.
CONFIDENT = 0.7
#: Measurements per phalange before its estimate replaces the template's.
MIN_MEASUREMENTS = 15


@dataclass(frozen=True)
class HandShapeEstimate:
    """Phalange lengths ``(5, 3)`` mm with their robust spread (MAD, mm) and measurement counts,
    and the digits' base joints ``(5, 3)`` mm in the hand frame (None until measured)."""

    phalange_lengths: np.ndarray
    length_spread_mm: np.ndarray
    measurements: np.ndarray
    base_joints: np.ndarray | None

    def to_model(self, template: HandModel) -> HandModel:
        """``template`` reshaped to this estimate (phalanges with too few measurements keep theirs)."""
        known = self.measurements >= MIN_MEASUREMENTS
        lengths = np.where(known, self.phalange_lengths, template.phalange_lengths)
        return template.with_shape(lengths, self.base_joints)


class HandShapeEstimator:
    """Accumulates confident depth frames and estimates the hand shape; not thread-safe.

    Keeps at most ``max_frames`` recent frames (the median over a minute of 30 Hz frames is
    cheap), so a long session keeps adapting without growing.
    """

    def __init__(self, template: HandModel, max_frames: int = 3600):
        self.template = template
        self.max_frames = int(max_frames)
        self._lengths = np.empty((0, len(cv.FINGERS), 3))
        self._length_ok = np.empty((0, len(cv.FINGERS), 3), bool)
        self._base = np.empty((0, len(cv.FINGERS), 3))

    def update(self, joints, confidence) -> HandShapeEstimate:
        """Add depth frames: ``joints (n, 21, 3)`` mm with ``confidence (n, 21)`` in [0, 1]."""
        joints = np.asarray(joints, float).reshape(-1, cv.N_HD_JOINTS, 3)
        confidence = np.asarray(confidence, float).reshape(-1, cv.N_HD_JOINTS)
        if len(confidence) != len(joints):
            raise ValueError(f"{len(joints)} frames of joints but {len(confidence)} of confidences")
        sure = (confidence >= CONFIDENT) & np.all(np.isfinite(joints), axis=-1)
        joints = np.where(np.isfinite(joints), joints, 0.0)
        perp = perpendicular_components(joints, self.template)
        raw = phalange_lengths_from_joints(joints)
        in_plane = np.sqrt(np.maximum(raw**2 - np.sum(perp**2, axis=-1), 0.0))
        chain_ok = sure[:, cv.FINGER_CHAINS]
        length_ok = chain_ok[..., 1:] & chain_ok[..., :-1]
        palm_ok = np.all(sure[:, cv.PALM_JOINTS], axis=-1)
        rot, origin = hand_frame_from_joints(joints, self.template)
        base = np.einsum("nji,nfj->nfi", rot, joints[:, cv.FINGER_CHAINS[:, 0]] - origin[:, None, :])
        base[~palm_ok] = np.nan
        keep = slice(-self.max_frames, None)
        self._lengths = np.concatenate([self._lengths, in_plane])[keep]
        self._length_ok = np.concatenate([self._length_ok, length_ok])[keep]
        self._base = np.concatenate([self._base, base])[keep]
        return self.estimate()

    def estimate(self) -> HandShapeEstimate:
        """The current estimate (the template's lengths where nothing was measured yet)."""
        samples = np.where(self._length_ok, self._lengths, np.nan)
        count = self._length_ok.sum(axis=0)
        median = _nanmedian(samples)
        spread = _nanmedian(np.abs(samples - median))
        base = _nanmedian(self._base) if np.isfinite(self._base).any() else None
        lengths = np.where(count > 0, median, self.template.phalange_lengths)
        spread = np.where(count > 0, spread, np.inf)
        if base is not None and not np.all(np.isfinite(base)):
            base = None
        return HandShapeEstimate(phalange_lengths=lengths, length_spread_mm=spread, measurements=count, base_joints=base)


def _nanmedian(x: np.ndarray) -> np.ndarray:
    """``np.nanmedian(x, axis=0)`` (NaN where a column is all NaN), by one sort: NumPy's loops over
    the columns in Python for more than 600 rows, and this runs at every calibration tick."""
    if len(x) == 0:
        return np.full(x.shape[1:], np.nan)
    ordered = np.sort(x, axis=0)  # NaNs last
    n = np.count_nonzero(~np.isnan(x), axis=0)
    lo = np.take_along_axis(ordered, np.maximum((n - 1) // 2, 0)[None], axis=0)[0]
    hi = np.take_along_axis(ordered, (n // 2)[None], axis=0)[0]
    return np.where(n > 0, (lo + hi) / 2.0, np.nan)
