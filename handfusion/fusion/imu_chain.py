"""The IMU stage: each IMU's causal AHRS, the arm chain read at a time, its depth anchors and their drift.

The arm chain (shoulder, upper arm, forearm, hand; :class:`~handfusion.sensors.imu.ArmCalibration`) places
the hand from the three IMUs' orientations.  Confident depth frames consistent with it *anchor* it: the mean
offset between the camera's hand frame and the chain's over the last ``anchor_s`` corrects the chain's
wrist (and, before the arm is calibrated, its rotation), and how fast that offset moves while the camera
sees the hand tells how fast the un-anchored chain will go wrong once it does not.

The anchored chain's shoulder is tracked (:mod:`~handfusion.sensors.imu.shoulder`): each consistent depth
frame measures it (its wrist less the chain's arm vector), the upper-arm IMU's acceleration carries it
between frames, and once the frames stop it settles where the anchors' mean offset puts it (the anchored
chain as it was).  A swaying trunk no longer drags the anchored wrist half a second behind.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np

from ..hand.rotations import nearest_rotation
from ..sensors.imu.calibration import ArmCalibration, ArmPrior
from ..sensors.imu.shoulder import ShoulderFilter, shoulder_acceleration
from ..sensors.imu.streaming import OrientationFilter
from ..wearable import DEFAULT_PLACEMENTS, SEGMENTS
from .admission import TIME_EPS_S

#: s of anchor offsets averaged (against depth noise) to see how fast the offset moves.
_DRIFT_WINDOW_S = 0.25
#: Anchor offsets needed in that window to measure the drift at all.
_DRIFT_MIN_ANCHORS = 3
#: The measured drift comes down slowly: per calibration tick, the weights of the last rate and the new one
#: (it goes up at once: a chain that drifted fast once will again at that pose).
_DRIFT_OLD_NEW = (0.7, 0.3)
#: The last drift measurement is compared with only while at most this many calibration ticks old.
_DRIFT_MAX_TICKS = 2.0
#: s: an IMU's last sample older than this at a query time does not hold that time back (see :meth:`ImuChain.imu_time`).
_IMU_TIME_WINDOW_S = 0.05
#: Chain readings kept: a tick, its depth frame's time, and the next frame's (gate, anchor).
_CHAIN_CACHE_SIZE = 4
#: An un-anchored calibrated chain's wrist error, in units of ``imu_wrist_sigma_mm`` (its shoulder and arm
#: lengths are off by a centimetre or two).
_UNANCHORED_WRIST_FACTOR = 3
#: s of the tracked shoulder's past positions kept (a depth frame's time is read at the tick after it).
_SHOULDER_HISTORY_S = 1.0
#: The upper-arm IMU's offset from the elbow in its segment's frame (mm) when the session names none.
DEFAULT_UPPER_ARM_OFFSET_MM = next(p.offset_mm for p in DEFAULT_PLACEMENTS if p.segment == "upper_arm")


class ChainReading(NamedTuple):
    """The un-anchored arm chain at one time: hand rotation ``(3, 3)``, wrist ``(3,)`` mm, their confidences,
    the forearm's rotation ``(3, 3)`` and its confidence (each in [0, 1]; 0: not there)."""

    hand_rotation: np.ndarray
    wrist_mm: np.ndarray
    hand_confidence: float
    wrist_confidence: float
    forearm_rotation: np.ndarray
    forearm_confidence: float


class ImuPose(NamedTuple):
    """The anchored IMU hand frame at one time and its predicted errors (``wrist_sigma_mm`` inf: not placed)."""

    rotation: np.ndarray
    wrist_mm: np.ndarray
    rotation_sigma_rad: float
    wrist_sigma_mm: float


class Anchor(NamedTuple):
    """A consistent depth frame's offset from the chain at ``t`` s: ``rotation`` ``(3, 3)`` (depth hand frame
    times the chain's transposed), ``wrist_mm`` ``(3,)`` or None (the chain's wrist not placed), and the depth
    frame's own hand frame (to measure the offsets again against a new arm calibration)."""

    t: float
    rotation: np.ndarray
    wrist_mm: np.ndarray | None
    label_rotation: np.ndarray
    label_wrist_mm: np.ndarray


class HeldOrientations:
    """A causal view of an IMU's filter for the arm chain: the orientation of its last sample at or
    before each query time (no interpolation towards later samples, which may not have arrived).  A
    tick's read (:meth:`at_one`) has no confidence before the sample that completed the filter's
    start-up window; a fit's (:meth:`at`), made later, takes the window's orientations."""

    def __init__(self, orientation_filter: OrientationFilter):
        self._f = orientation_filter
        self.name = orientation_filter.name
        self.max_gap_s = orientation_filter.max_gap_s

    def __len__(self) -> int:
        return len(self._f)

    @property
    def timestamps(self) -> np.ndarray:
        return self._f.timestamps

    @property
    def issues(self) -> tuple[str, ...]:
        return self._f.issues

    def at(self, timestamps) -> tuple[np.ndarray, np.ndarray]:
        q = np.atleast_1d(np.asarray(timestamps, float))
        stamps = self._f.timestamps
        if len(stamps) == 0:
            return np.broadcast_to(np.eye(3), (len(q), 3, 3)).copy(), np.zeros(len(q))
        k = np.searchsorted(stamps, q + TIME_EPS_S, side="right") - 1
        kc = np.clip(k, 0, len(stamps) - 1)
        conf = np.where((k >= 0) & (q - stamps[kc] <= self.max_gap_s), self._f.confidence[kc], 0.0)
        return np.array(self._f.rotations[kc]), conf

    def at_one(self, t: float) -> tuple[np.ndarray, float]:
        """:meth:`at` for one time: ``(3, 3)`` and a confidence (the tick's path: a tenth of the time)."""
        last = self._f.last_at(t + TIME_EPS_S)
        if last is None:
            return np.eye(3), 0.0
        time, rot, conf = last  # before the first sample: that one's rotation, no confidence
        ok = time <= t + TIME_EPS_S and t - time <= self.max_gap_s and t >= self._f.ready_since
        return rot, conf if ok else 0.0


class FrozenOrientations:
    """:class:`HeldOrientations` read once at ``timestamps (n,)`` s (sorted): ``at`` answers for
    those times only, whatever the filter takes in later (for a fit in another process or thread)."""

    def __init__(self, held: HeldOrientations, timestamps):
        self.name = held.name
        self._t = np.asarray(timestamps, float)
        self._rot, self._conf = held.at(self._t)

    def at(self, timestamps) -> tuple[np.ndarray, np.ndarray]:
        q = np.atleast_1d(np.asarray(timestamps, float))
        k = np.clip(np.searchsorted(self._t, q), 0, max(len(self._t) - 1, 0))
        if not len(self._t) or not np.array_equal(self._t[k], q):
            raise ValueError("orientations were read at other times than these")
        return self._rot[k], self._conf[k]


class ImuChain:
    """The three IMUs' AHRS and the arm chain they drive, anchored by consistent depth frames.

    ``noise``: the IMU chain's error model (:class:`~.options.NoiseOptions`); ``imu``: its
    :class:`~.options.ImuOptions`; ``nominal_mountings``: ``{segment: (3, 3)}`` (the chain is there only
    with all three); ``side``: the arm's side; ``upper_arm_offset_mm``: where the upper-arm IMU sits,
    ``(3,)`` mm from the elbow in the segment's frame (its lever arm for the shoulder's acceleration)."""

    def __init__(self, noise, imu, nominal_mountings: dict, side: str, upper_arm_offset_mm=DEFAULT_UPPER_ARM_OFFSET_MM):
        self.noise, self.options = noise, imu
        self.nominal_mountings = dict(nominal_mountings or {})
        self.prior = ArmPrior.for_side(side)
        self.arm: ArmCalibration | None = (
            ArmCalibration.nominal(self.nominal_mountings, self.prior) if len(self.nominal_mountings) == len(SEGMENTS) else None
        )
        self.filters = {s: OrientationFilter(s, init_s=imu.init_s) for s in SEGMENTS}
        self.held = {s: HeldOrientations(f) for s, f in self.filters.items()}
        self.anchors: deque[Anchor] = deque()
        self._anchor_means = {}  # the anchors' mean offsets, until they change (see anchor_mean)
        self._offset_seen = None  # (t, mean anchor offset, arm) at the last calibration tick
        self.wrist_drift_mm_per_s = None  # measured drift of the anchor offset (see measure_wrist_drift)
        self.last_label_t = -math.inf  # s, the last consistent depth frame
        self.arm_fit_t = -math.inf  # s, when the arm calibration in use was started (its labels end there)
        self._chain_cache = {}  # (time, arm) -> ChainReading; the oldest entry goes first
        self._shoulder_cache = {}  # the same keys -> the posture model's shoulder (3,) mm that reading hung from
        self.upper_arm_offset_mm = np.asarray(upper_arm_offset_mm, float)
        self.shoulder = ShoulderFilter() if imu.track_shoulder else None
        self._raw = deque()  # (t, gyro (3,), accel (3,)) of the upper-arm IMU's samples, for the shoulder
        self._shoulder_t = -math.inf  # s, the last upper-arm sample the shoulder filter took
        self._shoulder_restart = -math.inf  # the upper-arm AHRS's last restart the filter knows of
        self._shoulder_last_target = None  # (t, (3,) mm) the posture model's shoulder at the last sample
        self._shoulder_history = deque()  # (t, (3,) mm) the filter's shoulder after each sample

    def take_upper_arm(self, timestamps, gyro, accel) -> None:
        """The upper-arm IMU's samples as pushed to its AHRS (``(k,)`` s, ``(k, 3)`` rad/s, m/s^2; NaN:
        invalid): the shoulder filter's input."""
        if self.shoulder is None:
            return
        for t, w, a in zip(np.asarray(timestamps, float), np.asarray(gyro, float), np.asarray(accel, float)):
            self._raw.append((float(t), w, a))
        if not self._tracks_shoulder():  # not tracked (yet): only the last samples could be wanted
            while self._raw and self._raw[0][0] < self._raw[-1][0] - _SHOULDER_HISTORY_S:
                self._raw.popleft()

    def _advance_shoulder(self, t_imu: float) -> None:
        """The shoulder filter taken through the upper-arm samples after its last one up to ``t_imu`` s."""
        f, arm = self.filters["upper_arm"], self.arm
        raw = self._raw
        while raw and raw[0][0] <= self._shoulder_t + TIME_EPS_S:
            raw.popleft()
        take = []
        while raw and raw[0][0] <= t_imu + TIME_EPS_S:
            take.append(raw.popleft())
        if not take:
            return
        restart = f.last_restart_at(take[-1][0] + TIME_EPS_S)
        if restart > self._shoulder_restart:  # a new AHRS: another earth frame, a new bias
            self._shoulder_restart = restart
            self.shoulder.reset()
        times = np.array([x[0] for x in take])
        rot_u, c_u = self.held["upper_arm"].at(times)
        rot_f, c_f = self.held["forearm"].at(times)
        gyro, accel = np.array([x[1] for x in take]), np.array([x[2] for x in take])
        lever = arm.mountings["upper_arm"].T @ (arm.upper_arm_mm * np.array([0.0, 1.0, 0.0]) + self.upper_arm_offset_mm)
        acc = shoulder_acceleration(times, rot_u, arm.imu_to_camera("upper_arm"), gyro, accel, lever)
        y_u = arm.segment_rotations("upper_arm", rot_u)[:, :, 1]
        y_f = arm.segment_rotations("forearm", rot_f)[:, :, 1]
        # Where the anchored chain puts the shoulder: the posture model's plus the anchors' mean offset
        # (without the camera the tracked chain becomes the anchored one).
        target = arm.shoulder_at(y_u, y_f)
        offset = self.anchor_mean("wrist")
        if offset is not None:
            target = target + offset
        known = (c_u > 0) & np.isfinite(acc).all(axis=1)
        last = self._shoulder_last_target
        for k, t in enumerate(times):  # a tick takes one or two samples; each step is a few 3x3 products
            tgt = target[k] if c_f[k] > 0 and c_u[k] > 0 else None
            tgt_v = None
            if tgt is not None and last is not None and 0.0 < t - last[0] <= self.shoulder.settings.max_step_s:
                tgt_v = (tgt - last[1]) / (t - last[0])
            last = (t, tgt) if tgt is not None else None
            self.shoulder.predict(t, acc[k] if known[k] else None, tgt, tgt_v)
            if self.shoulder.started:
                self._shoulder_history.append((t, self.shoulder.position.copy()))
        self._shoulder_last_target = last
        self._shoulder_t = times[-1]
        while self._shoulder_history and self._shoulder_history[0][0] < t_imu - _SHOULDER_HISTORY_S:
            self._shoulder_history.popleft()

    def _tracks_shoulder(self) -> bool:
        """Whether the shoulder is tracked: asked for, and the arm calibration found it moving with the arm
        (for a still shoulder the anchors' mean over ``anchor_s`` is the better estimate; ``docs/fusion.md``)."""
        return self.shoulder is not None and self.arm is not None and self.arm.calibrated and self.arm.moves_shoulder

    def tracked_shoulder(self, t_imu: float) -> np.ndarray | None:
        """``(3,)`` mm: the tracked shoulder at the upper-arm sample at or before ``t_imu`` s, or None (not
        tracked, or not yet measured)."""
        if self.shoulder is None or self.arm is None or not self.arm.calibrated:
            return None
        if t_imu > self._shoulder_t + TIME_EPS_S:
            self._advance_shoulder(t_imu)
        if not self.shoulder.started:
            return None
        for t, p in reversed(self._shoulder_history):
            if t <= t_imu + TIME_EPS_S:
                return p
        return None

    def ready(self, t: float) -> bool:
        """Whether the arm chain may be read at ``t`` s: the hand IMU's start-up window was complete by then
        (whenever its later samples arrived)."""
        return self.arm is not None and t >= self.filters["hand"].ready_since

    def imu_time(self, t: float) -> float:
        """The latest IMU sample time at or before ``t`` (the earliest over the IMUs): what the chain is
        read at, so a tick never depends on samples after it, however they were chunked."""
        times = [t]
        for f in self.filters.values():
            last = f.last_at(t + TIME_EPS_S)
            if last is not None and last[0] <= t + TIME_EPS_S and t - last[0] < _IMU_TIME_WINDOW_S:
                times.append(last[0])
        return min(times)

    def chain_at(self, t: float) -> ChainReading:
        """The un-anchored arm chain at ``t`` (cached per time and calibration: a depth frame's time is
        asked for by the gate, the anchor and the tick).

        The chain of :func:`~handfusion.sensors.imu.estimate_arm` for one time, without its reports."""
        # Keyed by the time asked for: all IMU samples up to it are in when it is first asked (a tick
        # waits for them), so its IMU time stays what it was.
        key = (t, id(self.arm))
        cached = self._chain_cache.get(key)
        if cached is None:
            t_imu = self.imu_time(t)
            arm, rot, conf = self.arm, {}, {}
            for segment, held in self.held.items():
                r, conf[segment] = held.at_one(t_imu)
                rot[segment] = arm.segment_rotations(segment, r)
            y_u, y_f = rot["upper_arm"][:, 1], rot["forearm"][:, 1]
            shoulder = arm.shoulder_at(y_u, y_f) if arm.moves_shoulder else arm.shoulder_mm
            wrist = shoulder + arm.upper_arm_mm * y_u + arm.forearm_mm * y_f
            cached = ChainReading(
                rot["hand"], wrist, conf["hand"], min(conf["forearm"], conf["upper_arm"]), rot["forearm"], conf["forearm"]
            )
            if len(self._chain_cache) >= _CHAIN_CACHE_SIZE:
                self._shoulder_cache.pop(next(iter(self._chain_cache)), None)
                self._chain_cache.pop(next(iter(self._chain_cache)))
            self._chain_cache[key] = cached
            self._shoulder_cache[key] = shoulder
        return cached

    def restarted_since_calibration(self, t: float) -> bool:
        """Whether an IMU's AHRS restarted (after a gap) later than the arm calibration in use was started
        and than the newest camera anchor, by ``t`` s: its heading is then a new filter's (taken afresh
        from a field that may be disturbed), so the chain counts as uncalibrated in rotation."""
        t_imu = self.imu_time(t)
        restart = max(f.last_restart_at(t_imu) for f in self.filters.values())
        return restart > max(self.arm_fit_t, self.anchors[-1].t if self.anchors else -math.inf)

    def pose(self, t: float) -> ImuPose | None:
        """The anchored IMU hand frame at ``t`` with its predicted errors, or None."""
        if not self.ready(t):
            return None
        rot, wrist, c_h, c_w, *_ = self.chain_at(t)
        if c_h <= 0:
            return None
        noise = self.noise
        anchored = bool(self.anchors)
        if anchored and (self.options.anchor_rotation or not self.arm.calibrated):
            # Once calibrated, the chain's orientation is better than a second of depth frames
            # (about 4 deg against 9-10 deg): only an uncalibrated chain is anchored in rotation.
            rot = self.anchor_mean("rotation") @ rot
        offset = self.anchor_mean("wrist")
        tracked = self.tracked_shoulder(self.imu_time(t)) if offset is not None and self._tracks_shoulder() else None
        if tracked is not None:  # the tracked shoulder: the anchors' offset, followed between depth frames
            wrist = wrist - self._shoulder_cache[(t, id(self.arm))] + tracked
        elif offset is not None:
            wrist = wrist + offset
        age = max(0.0, t - self.last_label_t) if anchored else 0.0
        factor = 1.0 if self.arm.calibrated and not self.restarted_since_calibration(t) else noise.uncalibrated_imu_factor
        sigma_rot = factor * (noise.imu_rotation_sigma_rad + noise.imu_drift_rad_per_s * age) / c_h
        anchored_wrist = offset is not None
        if c_w <= 0 or not (anchored_wrist or self.arm.calibrated):
            sigma_wrist = math.inf  # the nominal arm places the wrist only to a few decimetres
        else:  # an un-anchored calibrated chain: its shoulder and arm lengths are off by a centimetre or two
            drift = max(noise.imu_drift_mm_per_s, self.wrist_drift_mm_per_s or 0.0)
            sigma_wrist = (
                factor * (noise.imu_wrist_sigma_mm * (1 if anchored_wrist else _UNANCHORED_WRIST_FACTOR) + drift * age) / c_w
            )
        return ImuPose(rot, wrist, sigma_rot, sigma_wrist)

    def anchor(self, td: float, rotation: np.ndarray, wrist_mm: np.ndarray) -> None:
        """A consistent depth frame at ``td`` s (its hand frame ``rotation (3, 3)``, ``wrist_mm (3,)``)
        anchors the chain."""
        self.last_label_t = td
        if self.ready(td):
            rot, wrist, c_h, c_w, *_ = self.chain_at(td)
            if c_h > 0:
                self.anchors.append(Anchor(td, rotation @ rot.T, wrist_mm - wrist if c_w > 0 else None, rotation, wrist_mm))
            if c_w > 0 and self._tracks_shoulder():
                # The camera's wrist less the chain's arm vector: where the shoulder is.
                self.tracked_shoulder(self.imu_time(td))  # the filter brought to the frame's time
                self.shoulder.update(self.imu_time(td), wrist_mm - wrist + self._shoulder_cache[(td, id(self.arm))])
        while self.anchors and self.anchors[0].t < td - self.options.anchor_s:
            self.anchors.popleft()
        self._anchor_means = {}

    def adopt_arm(self, arm: ArmCalibration, started_t: float) -> None:
        """Put a new arm calibration (whose labels end at ``started_t`` s) in use; the anchors' offsets are
        measured against the new chain."""
        self.arm, self.arm_fit_t = arm, started_t
        if self.shoulder is not None:
            # Another arm vector and earth-to-camera rotation: another shoulder, another bias in the camera
            # frame.  The next consistent depth frame starts the filter again.
            self.shoulder.reset()
            self._shoulder_history.clear()
        fresh = deque()
        for a in self.anchors:
            chain_rot, chain_wrist, c_h, c_w, *_ = self.chain_at(a.t)
            if c_h > 0:
                fresh.append(
                    Anchor(
                        a.t,
                        a.label_rotation @ chain_rot.T,
                        a.label_wrist_mm - chain_wrist if c_w > 0 else None,
                        a.label_rotation,
                        a.label_wrist_mm,
                    )
                )
        self.anchors = fresh
        self._anchor_means = {}

    def anchor_mean(self, which: str):
        """The anchors' mean ``"rotation"`` offset (3, 3) or ``"wrist"`` offset (3,) (None without any);
        kept until the anchors change (a tick and its depth frame ask several times)."""
        if which not in self._anchor_means:
            if which == "rotation":
                mean = nearest_rotation(np.mean([a.rotation for a in self.anchors], axis=0)) if self.anchors else None
            else:
                offsets = [a.wrist_mm for a in self.anchors if a.wrist_mm is not None]
                mean = np.mean(offsets, axis=0) if offsets else None
            self._anchor_means[which] = mean
        return self._anchor_means[which]

    def measure_wrist_drift(self, t: float, interval_s: float) -> None:
        """How fast the anchored chain's wrist offset moves while the camera sees the hand (mm/s, smoothed):
        how fast the chain's wrist goes wrong once it is not anchored any more.  A chain calibrated on a
        few seconds of labels can drift by tens of mm/s, far more than ``imu_drift_mm_per_s``.  Called every
        calibration tick (``interval_s`` apart)."""
        recent = [a.wrist_mm for a in self.anchors if a.wrist_mm is not None and a.t >= t - _DRIFT_WINDOW_S]
        if len(recent) < _DRIFT_MIN_ANCHORS:
            return
        mean, seen = np.mean(recent, axis=0), self._offset_seen
        if seen is not None and seen[2] is self.arm and 0.0 < t - seen[0] <= _DRIFT_MAX_TICKS * interval_s:
            rate = float(np.linalg.norm(mean - seen[1])) / (t - seen[0])
            # Up at once, down slowly: a chain that drifted fast once will again at that pose.
            old = self.wrist_drift_mm_per_s or 0.0
            self.wrist_drift_mm_per_s = max(rate, _DRIFT_OLD_NEW[0] * old + _DRIFT_OLD_NEW[1] * rate)
        self._offset_seen = (t, mean, self.arm)

    def forget_before(self, t: float) -> None:
        """The AHRS keep no orientations before ``t`` s (the arm fit reads the labels' window, the chain the last samples)."""
        for f in self.filters.values():
            f.forget_before(t)
        while self._raw and self._raw[0][0] < t:  # samples the shoulder filter never took (no calibrated arm)
            self._raw.popleft()
