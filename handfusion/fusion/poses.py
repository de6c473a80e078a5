"""What the tracker emits: one :class:`FusedPose` per output tick, stacked into a :class:`FusedTrack`, and
what its self-calibration learnt (:class:`CalibrationState`).  Their arrays are read-only."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from .. import conventions as cv
from ..memory import release_freed_memory

if TYPE_CHECKING:  # only a name here: the poses stay importable without the IMU estimators (scipy)
    from ..sensors.imu.calibration import ArmCalibration

#: The modalities whose share of each fused pose is reported, in this order.
MODALITIES: tuple[str, ...] = ("depth", "glove", "imu")
#: The per-modality outputs kept for evaluation (``keep_modalities``).
METHODS: tuple[str, ...] = ("depth", "glove", "glove_calibrated", "glove_imu", "fused")


#: A :class:`FusedTrack`'s per-tick arrays besides its methods', in the order of its fields.
_TRACK_FIELDS = ("timestamps", "dofs", "joints", "dof_confidence", "joint_confidence", "shares", "depth_confidence")


def _read_only(value):
    """A read-only view of an array (None stays None): the caller's array is not frozen, the value is."""
    if value is None:
        return None
    view = np.asarray(value).view()
    view.flags.writeable = False
    return view


def _read_only_methods(methods: dict) -> dict:
    return {name: (_read_only(dofs), _read_only(joints)) for name, (dofs, joints) in methods.items()}


@dataclass(frozen=True, eq=False)
class CalibrationState:
    """What the tracker's self-calibration has learnt (:meth:`~.tracker.Tracker.calibration_state`).

    Attributes:
        phalange_lengths_mm: ``(5, 3)`` the user's bone lengths (thumb to pinky, base to tip).
        base_joints_mm: ``(5, 3)`` the digits' base joints in the hand frame (the wrist its origin), or None.
        glove_refits_adopted: glove mapping refits put in use.
        glove_coverage_fraction: ``(20,)`` per articulation DOF, the share of its range the calibration
            labels covered (None: not reported).
        arm: the :class:`~handfusion.sensors.imu.ArmCalibration` in use (None without the IMUs' mountings;
            ``arm.calibrated`` False while it is the nominal one).
    """

    phalange_lengths_mm: np.ndarray
    base_joints_mm: np.ndarray | None = None
    glove_refits_adopted: int = 0
    glove_coverage_fraction: np.ndarray | None = None
    arm: ArmCalibration | None = None

    def __post_init__(self):
        lengths = np.asarray(self.phalange_lengths_mm, float)
        if lengths.shape != (len(cv.FINGERS), 3):
            raise ValueError(f"CalibrationState.phalange_lengths_mm must be ({len(cv.FINGERS)}, 3) mm, got shape {lengths.shape}")
        object.__setattr__(self, "phalange_lengths_mm", _read_only(lengths))
        if self.base_joints_mm is not None:
            base = np.asarray(self.base_joints_mm, float)
            if base.shape != (len(cv.FINGERS), 3):
                raise ValueError(f"CalibrationState.base_joints_mm must be ({len(cv.FINGERS)}, 3) mm, got shape {base.shape}")
            object.__setattr__(self, "base_joints_mm", _read_only(base))
        if self.glove_coverage_fraction is not None:
            object.__setattr__(self, "glove_coverage_fraction", _read_only(np.asarray(self.glove_coverage_fraction, float)))

    def to_dict(self) -> dict:
        """JSON-able: arrays as nested lists, ``arm`` as :meth:`~handfusion.sensors.imu.ArmCalibration.to_dict` (or None)."""
        return {
            "phalange_lengths_mm": self.phalange_lengths_mm.tolist(),
            "base_joints_mm": None if self.base_joints_mm is None else self.base_joints_mm.tolist(),
            "glove_refits_adopted": int(self.glove_refits_adopted),
            "glove_coverage_fraction": None if self.glove_coverage_fraction is None else self.glove_coverage_fraction.tolist(),
            "arm": None if self.arm is None else self.arm.to_dict(),
        }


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

    def __post_init__(self):
        for name in ("dofs", "joints", "dof_confidence", "joint_confidence", "shares", "depth_confidence"):
            object.__setattr__(self, name, _read_only(getattr(self, name)))
        object.__setattr__(self, "methods", _read_only_methods(self.methods))


@dataclass(frozen=True, eq=False)
class FusedTrack:
    """Fused poses of ``n`` ticks stacked: ``timestamps (n,)``, ``dofs (n, N_DOF)``,
    ``joints (n, 21, 3)``, ``dof_confidence (n, N_DOF)``, ``joint_confidence (n, 21)``,
    ``shares (n, 3)``, ``depth_confidence (n, 21)``; ``methods`` ``{method: (dofs (n, N_DOF), joints (n, 21, 3))}``; ``issues``; ``calibration``
    (the :class:`CalibrationState` at the end, or None); ``depth_poses``: the depth estimates the tracker made
    of a recording's frames, one per frame (a :class:`~handfusion.sensors.depth.pose.DepthPoseSequence`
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
    calibration: CalibrationState | None = None
    depth_poses: object = None

    def __post_init__(self):
        for name in _TRACK_FIELDS:
            object.__setattr__(self, name, _read_only(getattr(self, name)))
        object.__setattr__(self, "methods", _read_only_methods(self.methods))
        object.__setattr__(self, "issues", tuple(self.issues))

    def __len__(self) -> int:
        return len(self.timestamps)

    def __reduce__(self):
        # Pickled (a worker's result sent to the process that gathers them) with each buffer once: an
        # array viewing one value (a glove's NaN joints) goes as that value and its shape, not as its
        # n copies, and an array viewing the fused method's (the fused pose's) as a reference to it.
        fused = self.methods.get("fused", ())
        fields = tuple(_packed(getattr(self, f), fused) for f in _TRACK_FIELDS)
        methods = {m: tuple(_packed(a) for a in arrays) for m, arrays in self.methods.items()}
        return _unpacked_track, (fields, methods, self.issues, self.calibration, self.depth_poses)

    @classmethod
    def from_poses(cls, poses, issues=(), calibration=None, depth_poses=None) -> FusedTrack:
        poses = list(poses)
        n = len(poses)

        def stack(get, shape):
            return np.array([get(p) for p in poses], float).reshape((n,) + shape)

        methods = {}
        for name in poses[0].methods if poses else ():
            methods[name] = (
                stack(lambda p: p.methods[name][0], (cv.N_DOF,)),
                stack(lambda p: p.methods[name][1], (cv.N_HD_JOINTS, 3)),
            )
        return cls(
            stack(lambda p: p.timestamp, ()),
            stack(lambda p: p.dofs, (cv.N_DOF,)),
            stack(lambda p: p.joints, (cv.N_HD_JOINTS, 3)),
            stack(lambda p: p.dof_confidence, (cv.N_DOF,)),
            stack(lambda p: p.joint_confidence, (cv.N_HD_JOINTS,)),
            stack(lambda p: p.shares, (len(MODALITIES),)),
            stack(lambda p: p.depth_confidence, (cv.N_HD_JOINTS,)),
            methods,
            tuple(issues),
            calibration,
            depth_poses,
        )

    def lean(self) -> FusedTrack:
        """The same values, a method's output that holds only NaN (a glove's joints) as a read-only
        view of one NaN and the fused pose's arrays shared with ``methods["fused"]`` where equal."""

        def lean(a: np.ndarray) -> np.ndarray:
            return np.broadcast_to(np.float64(np.nan), a.shape) if a.size and np.isnan(a).all() else a

        methods = {m: tuple(lean(np.asarray(a)) for a in arrays) for m, arrays in self.methods.items()}
        dofs, joints = self.dofs, self.joints
        if "fused" in methods:
            fused_dofs, fused_joints = methods["fused"]
            dofs = fused_dofs if np.array_equal(fused_dofs, dofs, equal_nan=True) else dofs
            joints = fused_joints if np.array_equal(fused_joints, joints, equal_nan=True) else joints
        return replace(self, dofs=dofs, joints=joints, methods=methods)

    @classmethod
    def concatenate(cls, tracks, issues=(), calibration=None, depth_poses=None) -> FusedTrack:
        """The ticks of ``tracks`` one after another (each with the same methods).

        A ``list`` of tracks is emptied: each field's blocks are let go once joined (and their heap
        handed back, :func:`~handfusion.memory.release_freed_memory`), so that where the caller
        keeps no other reference a recording's ticks are not held twice (blocks and whole) at the end."""
        kept = [t for t in tracks if len(t)] or list(tracks)[:1]
        if isinstance(tracks, list):
            tracks.clear()
        if not kept:
            return cls.from_poses([], issues, calibration, depth_poses)
        names = list(kept[0].methods)
        parts = {f: [getattr(t, f) for t in kept] for f in _TRACK_FIELDS}
        parts.update({(m, i): [t.methods[m][i] for t in kept] for m in names for i in (0, 1)})
        del kept

        def cat(key):
            arrays = parts.pop(key)
            if key in ("dofs", "joints") and "fused" in names:  # the fused pose's, viewing the fused method's
                i = ("dofs", "joints").index(key)
                if all(_same_view(a, t) for a, t in zip(arrays, fused_parts[i])):
                    return methods["fused"][i]
            if all(a.size > 1 and not any(a.strides) for a in arrays) and len({a[(0,) * a.ndim].tobytes() for a in arrays}) == 1:
                whole = np.broadcast_to(arrays[0][(0,) * arrays[0].ndim], (sum(map(len, arrays)), *arrays[0].shape[1:]))
            else:
                whole = np.concatenate(arrays)
            del arrays
            # The blocks' pages go back as each field is joined: freed, they would stay in the heap
            # in pieces too small for the whole fields still to come.
            release_freed_memory(collect=False)
            return whole

        # The fused method first, then the fused pose (where it views it), then the rest.
        fused_parts = tuple(list(parts.get(("fused", i), ())) for i in (0, 1))
        methods, fields = {}, {}
        if "fused" in names:
            methods["fused"] = (cat(("fused", 0)), cat(("fused", 1)))
            fields["dofs"], fields["joints"] = cat("dofs"), cat("joints")
        fused_parts = None
        methods = {m: methods[m] if m in methods else (cat((m, 0)), cat((m, 1))) for m in names}
        fields = {f: fields[f] if f in fields else cat(f) for f in _TRACK_FIELDS}
        return cls(*fields.values(), methods, tuple(issues), calibration, depth_poses)


def _same_view(a: np.ndarray, b: np.ndarray) -> bool:
    return a.__array_interface__ == b.__array_interface__


def _packed(a, fused=()):
    """What pickles ``a`` (:meth:`FusedTrack.__reduce__`): ``("fused", i)`` for a view of
    ``fused[i]``, ``("value", v, shape)`` for a view of one value ``v``, else the array."""
    if a is None:
        return None
    for i, f in enumerate(fused):
        if _same_view(a, f):
            return ("fused", i)
    if a.size > 1 and not any(a.strides):
        return ("value", a[(0,) * a.ndim], a.shape)
    return a


def _unpacked(packed, fused=()):
    if isinstance(packed, tuple):
        return fused[packed[1]] if packed[0] == "fused" else np.broadcast_to(packed[1], packed[2])
    return packed


def _unpacked_track(fields, methods, issues, calibration, depth_poses) -> FusedTrack:
    methods = {m: tuple(_unpacked(a) for a in arrays) for m, arrays in methods.items()}
    fused = methods.get("fused", ())
    return FusedTrack(*(_unpacked(f, fused) for f in fields), methods, issues, calibration, depth_poses)
