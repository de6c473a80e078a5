"""What the tracker emits: one :class:`FusedPose` per output tick, stacked into a :class:`FusedTrack`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import conventions as cv

#: The modalities whose share of each fused pose is reported, in this order.
MODALITIES: tuple[str, ...] = ("depth", "glove", "imu")
#: The per-modality outputs kept for evaluation (``keep_modalities``).
METHODS: tuple[str, ...] = ("depth", "glove", "glove_calibrated", "glove_imu", "fused")


@dataclass(frozen=True, eq=False)
class FusedPose:
    """The fused hand at one output tick.

    Attributes:
        timestamp: s.
        dofs: ``(N_DOF,)`` mm and rad (the wrist angles from the forearm IMU against the hand; held, at
            confidence 0, while it is not there).
        joints: ``(21, 3)`` mm, H_D joints in the camera frame.
        dof_confidence: ``(N_DOF,)`` in [0, 1].  joint_confidence: ``(21,)`` in [0, 1].
        shares: ``(3,)`` how much depth, glove and IMU contributed (:data:`MODALITIES`; sum 1, or 0 if
            nothing): half for the articulation (depth and glove), half for the global pose (depth and IMU).
        depth_confidence: ``(21,)`` the depth estimator's joint confidences used (0 without depth).
        methods: with ``keep_modalities``, ``{method: (dofs (N_DOF,), joints (21, 3))}`` for
            :data:`METHODS` (NaN where the method has no output).
    """

    timestamp: float
    dofs: np.ndarray
    joints: np.ndarray
    dof_confidence: np.ndarray
    joint_confidence: np.ndarray
    shares: np.ndarray
    depth_confidence: np.ndarray
    methods: dict = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class FusedTrack:
    """Fused poses of ``n`` ticks stacked: ``timestamps (n,)``, ``dofs (n, N_DOF)``,
    ``joints (n, 21, 3)``, ``dof_confidence (n, N_DOF)``, ``joint_confidence (n, 21)``,
    ``shares (n, 3)``, ``depth_confidence (n, 21)``; ``methods`` ``{method: (dofs (n, N_DOF), joints (n, 21, 3))}``; ``issues``; ``calibration``
    (:meth:`Tracker.calibration_state` at the end); ``depth_poses``: the depth estimates the tracker made
    of a recording's frames, one per frame (a :class:`~handfusion.sensors.depth.estimator.DepthPoseSequence`
    to re-run the fusion on without the network; None when the poses were given)."""

    timestamps: np.ndarray
    dofs: np.ndarray
    joints: np.ndarray
    dof_confidence: np.ndarray
    joint_confidence: np.ndarray
    shares: np.ndarray
    depth_confidence: np.ndarray
    methods: dict
    issues: tuple[str, ...] = ()
    calibration: dict = field(default_factory=dict)
    depth_poses: object = None

    def __len__(self) -> int:
        return len(self.timestamps)

    @classmethod
    def from_poses(cls, poses, issues=(), calibration=None, depth_poses=None) -> "FusedTrack":
        poses = list(poses)
        n = len(poses)

        def stack(get, shape):
            return np.array([get(p) for p in poses], float).reshape((n,) + shape)

        methods = {}
        for name in poses[0].methods if poses else ():
            methods[name] = (stack(lambda p: p.methods[name][0], (cv.N_DOF,)), stack(lambda p: p.methods[name][1], (cv.N_HD_JOINTS, 3)))
        return cls(
            stack(lambda p: p.timestamp, ()), stack(lambda p: p.dofs, (cv.N_DOF,)), stack(lambda p: p.joints, (cv.N_HD_JOINTS, 3)),
            stack(lambda p: p.dof_confidence, (cv.N_DOF,)), stack(lambda p: p.joint_confidence, (cv.N_HD_JOINTS,)),
            stack(lambda p: p.shares, (len(MODALITIES),)), stack(lambda p: p.depth_confidence, (cv.N_HD_JOINTS,)), methods,
            tuple(issues), dict(calibration or {}), depth_poses,
        )  # fmt: skip

    @classmethod
    def concatenate(cls, tracks, issues=(), calibration=None, depth_poses=None) -> "FusedTrack":
        """The ticks of ``tracks`` one after another (each with the same methods)."""
        tracks = [t for t in tracks if len(t)] or list(tracks)[:1]
        if not tracks:
            return cls.from_poses([], issues, calibration, depth_poses)

        def cat(get):
            return np.concatenate([get(t) for t in tracks])

        methods = {name: (cat(lambda t: t.methods[name][0]), cat(lambda t: t.methods[name][1])) for name in tracks[0].methods}
        return cls(
            cat(lambda t: t.timestamps), cat(lambda t: t.dofs), cat(lambda t: t.joints), cat(lambda t: t.dof_confidence),
            cat(lambda t: t.joint_confidence), cat(lambda t: t.shares), cat(lambda t: t.depth_confidence), methods,
            tuple(issues), dict(calibration or {}), depth_poses,
        )  # fmt: skip
