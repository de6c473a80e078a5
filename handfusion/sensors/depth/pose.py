"""What the depth estimator returns: :class:`DepthPose` (one frame's joints, confidences, crop and
timings) and :class:`DepthPoseSequence` (a recording's, stacked).

These are the values that leave ``sensors/depth`` for the tracker, the evaluation and the depth
cache; they carry no model and import nothing of the network.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ... import conventions as cv


@dataclass(frozen=True)
class DepthPose:
    """One frame's estimate.

    Attributes:
        joints: ``(21, 3)`` mm, H_D joints in the camera frame (NaN when no hand was found).
        confidence: ``(21,)`` in [0, 1]; 0 when no hand was found.
        hand_found: whether a hand was localised and estimated.
        timings: milliseconds per stage (``localise``, ``crop``, ``network``, ``voting``, ``confidence``,
            ``refine``, ``total``).
        centre: ``(3,)`` mm, the crop centre used (NaN if none).
        reason: why no hand was found ('' when one was).
        crop_source: where the crop centre came from: ``'previous'`` (the last pose's palm),
            ``'prior'`` (the external :class:`~.crop.CropPrior`), ``'blob'`` (the likeliest hand blob),
            ``'blob:2nd'``, ``'blob:3rd'``... (a later candidate, the earlier ones not confident);
            '' when nothing was cropped.
        other_hand_centre: ``(3,)`` mm, the hand end of the likeliest other hand-like blob (none of
            its ends within 150 mm of this hand's crop centre): a second hand, or whatever else looks
            most like one (the network ran on it only if it was nearly as hand-like); NaN if none
            was seen or the crop came from the previous pose or the prior alone.
        fit: the sphere-mesh model fitted to the observed depth (:class:`~.model_fit.ModelFit`),
            when the estimate ran with ``fit_model``; its E3D and E2D say how well the hand
            explains the frame.
        network_joints: ``(21, 3)`` mm, the network's joints where the fit moved them to
            :attr:`joints` (None: the joints are the network's).  Unlike :attr:`fit`, what a
            :class:`DepthPoseSequence` keeps of the fit.
        network: which of a :class:`~.cascade.DepthPoseCascade`'s networks found the hand (``'default'``,
            ``'mixed-cameras'``); '' from one estimator alone, or when no hand was found.
    """

    joints: np.ndarray
    confidence: np.ndarray
    hand_found: bool
    timings: dict = field(default_factory=dict)
    centre: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    reason: str = ""
    crop_source: str = ""
    other_hand_centre: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    fit: object = None
    network_joints: np.ndarray | None = None
    network: str = ""

    @property
    def joints_before_fit(self) -> np.ndarray:
        """``(21, 3)`` mm, the network's joints (:attr:`joints` where no fit ran)."""
        return self.joints if self.network_joints is None else self.network_joints

    @classmethod
    def not_found(cls, reason: str, timings: dict | None = None, crop_source: str = "") -> DepthPose:
        return cls(
            np.full((cv.N_HD_JOINTS, 3), np.nan),
            np.zeros(cv.N_HD_JOINTS),
            False,
            dict(timings or {}),
            reason=reason,
            crop_source=crop_source,
        )


class KeptPose(NamedTuple):
    """What a :class:`DepthPoseSequence` keeps of a :class:`DepthPose` (:meth:`of`): the pose
    without its model fit, crop and timings but the total, to keep a recording's poses for one."""

    joints: np.ndarray
    confidence: np.ndarray
    hand_found: bool
    total_ms: float
    reason: str
    joints_before_fit: np.ndarray

    @classmethod
    def of(cls, pose: DepthPose) -> KeptPose:
        return cls(
            pose.joints, pose.confidence, pose.hand_found, pose.timings.get("total", np.nan), pose.reason, pose.joints_before_fit
        )


@dataclass(frozen=True)
class DepthPoseSequence:
    """Estimates of ``N`` frames: ``joints (N, 21, 3)`` mm, ``confidence (N, 21)``, ``hand_found (N,)``,
    ``timings_ms (N,)`` total per frame, ``reasons`` why no hand was found ('' where one was),
    ``network_joints (N, 21, 3)`` mm the network's joints before the model fit (:attr:`DepthPose.joints_before_fit`;
    None: the joints are the network's)."""

    joints: np.ndarray
    confidence: np.ndarray
    hand_found: np.ndarray
    timings_ms: np.ndarray
    reasons: tuple = ()
    network_joints: np.ndarray | None = None

    def pose(self, index: int) -> DepthPose:
        """The :class:`DepthPose` of frame ``index`` (joints, confidence, hand found, network joints)."""
        network = None if self.network_joints is None else self.network_joints[index]
        return DepthPose(self.joints[index], self.confidence[index], bool(self.hand_found[index]), network_joints=network)

    @classmethod
    def from_poses(cls, poses) -> DepthPoseSequence:
        """The sequence of ``poses``, each a :class:`DepthPose` or its :class:`KeptPose`."""
        kept = [p if isinstance(p, KeptPose) else KeptPose.of(p) for p in poses]
        return cls(
            np.array([p.joints for p in kept]).reshape(-1, cv.N_HD_JOINTS, 3),
            np.array([p.confidence for p in kept]).reshape(-1, cv.N_HD_JOINTS),
            np.array([p.hand_found for p in kept], bool),
            np.array([p.total_ms for p in kept], float),
            tuple(p.reason for p in kept),
            np.array([p.joints_before_fit for p in kept]).reshape(-1, cv.N_HD_JOINTS, 3),
        )
