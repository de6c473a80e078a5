"""Stream admission: which samples the tracker takes, on its own clock, and the checks of what is pushed.

* :class:`StreamClock`: one input stream's timing (its last sample, clock offset, repeated values).
* :class:`Admission`: the streams together: samples out of time order are dropped, a clock that jumped is
  re-synchronised to the others', a silence of every stream is remembered (no ticks are made up for it),
  bit-identical runs of samples are a frozen sensor, implausible IMU readings are flagged
  (``docs/fusion.md``, "Sensor trouble").
* ``check_*``: the shapes and types of what a caller pushes; a wrong one is a ``ValueError`` naming it.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .. import conventions as cv
from ..sensors.depth.pose import DepthPose
from .issues import IssueLog

#: s: a later (or earlier) timestamp is no time (ticks 1/60 s apart stay representable).
MAX_TIME_S = 1e10
#: s: times this close count as the same (a sample "at or before" a tick; float rounding of k / hz).
TIME_EPS_S = 1e-9
#: A time within this many ticks of a tick falls on it (``ceil(t * hz - TICK_EPS)``).
TICK_EPS = 1e-9
#: A stream is complete up to a tick when its next sample is due after it: by its rate, the last sample
#: plus this share of its period (a sample's jitter keeps it within a quarter period of its slot).
_NEXT_SAMPLE_SHARE = 0.75
#: A clock is re-synchronised only if the other streams went on for this share of its out-of-line span
#: (else they are the ones that stopped) ...
_LIVE_SHARE = 0.25
#: ... and, when none went on, only after this many re-synchronisation times.
_STILL_RESYNC_FACTOR = 4


class StreamClock:
    """What the tracker knows about one input stream's timing (``rate_hz``: its nominal rate)."""

    def __init__(self, name: str, rate_hz: float):
        self.name = name
        self.period = 1.0 / rate_hz
        self.latest = -math.inf  # s on the tracker's clock, the last sample taken
        self.count = 0
        self.offset = 0.0  # s added to the stream's own timestamps (its clock re-synchronised)
        self.run = None  # [kind, first, last, tracker clock at first]: consecutive out-of-line samples
        self.same = 0  # bit-identical samples in a row up to the last one
        self.last_values = None
        self.last_gyro, self.last_t, self.trouble_t = np.full(3, np.nan), -math.inf, -math.inf  # IMU plausibility

    def complete_until(self, t: float, newest: float, stale_s: float) -> bool:
        """Whether nothing at or before ``t`` is still expected from this stream: it has a sample at
        or after ``t``, its next one (by its rate) falls after ``t``, or the other streams are
        ``stale_s`` past ``t`` without it (it is silent, lost or absent)."""
        return self.latest >= t or self.latest + _NEXT_SAMPLE_SHARE * self.period > t or newest - t > stale_s


class Admission:
    """The input streams' clocks and the checks every sample passes before the tracker uses it.

    ``options``: the tracker's :class:`~.options.AdmissionOptions`; ``rates_hz``: ``{stream: Hz}``;
    ``stale_s``: how long a tick waits for a silent stream; ``issues``: where trouble is noted."""

    def __init__(self, options, rates_hz: dict, stale_s: float, issues: IssueLog):
        self.options = options
        self.stale_s = stale_s
        self.issues = issues
        self.streams = {name: StreamClock(name, float(r)) for name, r in rates_hz.items()}
        self.newest = -math.inf  # s, the newest sample of any stream
        self.late_samples = 0  # samples dropped: out of time order, repeated, or while a clock re-synchronised
        self.clock_resyncs = 0  # times a stream's clock was re-synchronised to the others'
        self.gaps_skipped = 0  # silences of every stream longer than max_gap_s, not filled with ticks
        self._gaps = deque()  # (last sample before, first after) of such silences whose ticks are not skipped yet

    def complete_until(self, t: float) -> bool:
        """Whether every stream has delivered what it will deliver up to ``t`` s."""
        return all(s.complete_until(t, self.newest, self.stale_s) for s in self.streams.values())

    def admit(self, s: StreamClock, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which of the samples ``t (k,)`` s of stream ``s`` continue it, and their times on the
        tracker's clock (the stream's own plus its offset); the others are dropped and counted.

        A sample is out of line when its time is not finite, not after the stream's last sample (late,
        repeated, or a clock that went back), or more than ``max_lead_s`` past both that sample and every
        other stream (a clock that leapt).  Out-of-line samples in their own order spanning ``resync_s`` of
        the stream's clock are a clock that jumped: if the other streams went on meanwhile, the stream is
        re-synchronised to them (its later times shifted); if none did, they are the ones that stopped,
        and its times are taken as they are (``docs/fusion.md``, "Sensor trouble")."""
        cfg = self.options
        u = t + s.offset
        lead = self.newest + cfg.max_lead_s
        if len(u) == 1:  # a streamed sample: the same rule on floats
            u0 = float(u[0])
            in_order = u0 > s.latest and abs(u0) < MAX_TIME_S  # False for NaN
            leap = u0 > lead and u0 - s.latest > cfg.max_lead_s and self._others(s.name)
        else:
            prev = np.concatenate([[s.latest], u[:-1]])
            with np.errstate(invalid="ignore"):
                in_order = bool(np.all(u > prev) and np.all(np.abs(u) < MAX_TIME_S))  # False for any NaN
            # Only asked of samples in order (all finite): garbage times would make numpy warn here.
            leap = in_order and u[-1] > lead and self._others(s.name) and bool(np.any((u - prev > cfg.max_lead_s) & (u > lead)))
        if in_order and s.run is None and not leap:
            self._note_gap(float(u[0]))
            s.latest, s.count = float(u[-1]), s.count + len(u)
            self.newest = max(self.newest, s.latest)
            keep = np.ones(len(u), bool)
        else:
            keep = np.zeros(len(u), bool)
            u = np.array(u)
            for i in range(len(u)):
                before_last = float(t[-1]) - float(t[i])
                ui = self._admit_one(s, float(t[i]), before_last if math.isfinite(before_last) else 0.0)
                if ui is not None:
                    keep[i], u[i] = True, ui
        return keep, u

    def _admit_one(self, s: StreamClock, t: float, before_last_s: float = 0.0):
        """:meth:`admit` for one sample of an unusual push (``before_last_s`` before the push's last one,
        which arrived with it): its time on the tracker's clock, or None."""
        cfg = self.options
        u = t + s.offset
        behind = not abs(u) < MAX_TIME_S or u <= s.latest
        ahead = not behind and u - s.latest > cfg.max_lead_s and u > self.newest + cfg.max_lead_s and self._others(s.name)
        if not (behind or ahead):
            s.run = None
        else:
            self.late_samples += 1
            if not abs(u) < MAX_TIME_S:
                self.issues.note(
                    f"{s.name}: samples without a finite time (or beyond {MAX_TIME_S:g} s) are dropped", f"{s.name} time"
                )
                return None
            kind, run = ("behind" if behind else "ahead"), s.run
            if run is None or run[0] != kind:
                s.run = [kind, u, u, self.newest]
                self.issues.note(
                    f"{s.name}: samples out of time order are dropped (late, repeated or a clock that jumped)", f"{s.name} order"
                )
                return None
            if u <= run[2]:
                return None  # a late sample among them
            run[2] = u
            span = u - run[1]
            live = self.newest - run[3] >= _LIVE_SHARE * span  # the other streams went on meanwhile
            if span < cfg.resync_s or (not live and span < _STILL_RESYNC_FACTOR * cfg.resync_s):
                return None
            if live:  # it arrives now, with the other streams' newest samples
                target = max(self.newest - before_last_s, s.latest + s.period)
            else:  # nothing else goes on: a leap is taken as it is, a clock that went back continues
                target = u if ahead else s.latest + s.period
            self.late_samples -= 1
            s.run, shift = None, target - u
            if shift:
                s.offset += shift
                self.clock_resyncs += 1
                self.issues.note(
                    f"{s.name}: clock jumped by {-shift:+.3f} s at {target:.2f} s; its timestamps are shifted by "
                    f"{s.offset:+.3f} s since",
                    f"{s.name} clock",
                )
            u = target
        self._note_gap(u)
        s.latest, s.count = u, s.count + 1
        self.newest = max(self.newest, u)
        return u

    def _note_gap(self, t: float) -> None:
        """Remember a silence of every stream up to a sample at ``t`` longer than ``max_gap_s``."""
        if t - self.newest > self.options.max_gap_s and self.newest > -math.inf:
            self._gaps.append((self.newest, t))

    def skip_gaps(self, next_tick: int, output_hz: float) -> int:
        """The next tick's index: past a silence of every stream (once its stale ticks are done), the
        ticks resume at its end."""
        while self._gaps and next_tick / output_hz > self._gaps[0][0] + self.stale_s:
            start, end = self._gaps.popleft()
            first = math.ceil(end * output_hz - TICK_EPS)
            if first > next_tick:
                self.issues.note(
                    f"no samples from {start:.2f} to {end:.2f} s (nor in {self.gaps_skipped} earlier gaps): no poses "
                    "for that time",
                    "gap",
                )
                self.gaps_skipped += 1
                next_tick = first
        return next_tick

    def _others(self, name: str) -> bool:
        """Whether any stream other than ``name`` has delivered a sample."""
        return any(o.latest > -math.inf for n, o in self.streams.items() if n != name)

    def frozen(self, name: str, values: np.ndarray) -> np.ndarray:
        """``(k,)`` bool: which of a stream's samples ``values (k, m)`` repeat the ``frozen_samples - 1``
        before them bit for bit (a frozen sensor: real readings always carry noise)."""
        s = self.streams[name]
        prev = s.last_values if s.last_values is not None and s.last_values.shape == values.shape[1:] else None
        if len(values) == 1:  # a streamed sample: the same rule in a few operations
            v = values[0]
            repeat = prev is not None and bool(_same(v, prev).all()) and not bool(np.isnan(v).all())
            run = np.array([s.same + 1 if repeat else 1])
        else:
            before = np.concatenate([values[:1] if prev is None else prev[None], values[:-1]])
            same = np.all(_same(values, before), axis=1) & ~np.all(np.isnan(values), axis=1)
            if prev is None:
                same[0] = False
            index = np.arange(len(values))
            last_new = np.maximum.accumulate(np.where(same, -1, index))
            run = np.where(last_new >= 0, index - last_new + 1, s.same + index + 1)
        s.same, s.last_values = int(run[-1]), values[-1].copy()
        frozen = run >= self.options.frozen_samples
        if frozen.any():
            self.issues.note(
                f"{name}: values frozen ({self.options.frozen_samples} or more bit-identical samples in a row); "
                "treated as missing",
                f"{name} frozen",
            )
        return frozen

    def implausible_imu(self, name: str, t: np.ndarray, imu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(k,)`` bool each: the samples ``imu (k, 3, 3)`` (gyro rad/s, accelerometer m/s², magnetometer uT)
        at ``t (k,)`` s not to use (saturated, out of range, a gyro step no hand makes, frozen, or within
        ``imu_trouble_s`` after such a one: garbage that happens to look plausible comes among implausible
        samples), and those whose magnetometer is out of range."""
        cfg, s = self.options, self.streams[name]
        with np.errstate(invalid="ignore", over="ignore"):
            over = np.any(
                np.abs(imu) >= np.array([cfg.imu_gyro_range_rad_s, cfg.imu_accel_range_m_s2, cfg.imu_mag_range_ut])[:, None],
                axis=2,
            )
            gyro_before = np.concatenate([[s.last_gyro], imu[:-1, 0]])
            dt = np.maximum(np.diff(t, prepend=s.last_t), s.period)
            jump = np.linalg.norm(imu[:, 0] - gyro_before, axis=1) > cfg.imu_max_angular_accel_rad_s2 * dt
        flagged = over[:, 0] | over[:, 1] | jump | self.frozen(name, imu.reshape(len(t), 9))
        s.last_gyro, s.last_t = imu[-1, 0].copy(), float(t[-1])
        if not flagged.any() and t[0] - s.trouble_t >= cfg.imu_trouble_s:
            return flagged, over[:, 2]
        since = np.maximum.accumulate(np.where(flagged, t, s.trouble_t))
        s.trouble_t = float(since[-1])
        if flagged.any():
            self.issues.note(
                f"{name}: implausible readings (beyond full scale, a gyro step beyond "
                f"{cfg.imu_max_angular_accel_rad_s2:g} rad/s^2, or frozen); not used, nor {cfg.imu_trouble_s:g} s after",
                f"{name} implausible",
            )
        return t - since < cfg.imu_trouble_s, over[:, 2]


# --------------------------------------------------------------------------- what callers push


def check_times(value, what: str, single: bool = False) -> np.ndarray:
    """``(k,)`` float timestamps (s) from a time or ``(k,)`` times; ``ValueError`` naming ``what`` otherwise."""
    t = check_numbers(value, f"{what} timestamp")
    if t.ndim > 1 or t.size == 0 or (single and t.size != 1):
        raise ValueError(
            f"{what} timestamp must be {'one time' if single else 'one time or (k,) times'} in s, got shape {t.shape}"
        )
    return t.reshape(-1)


def check_numbers(value, what: str, dtype=float) -> np.ndarray:
    """``value`` as a numeric array (``dtype``, or its own numeric dtype when None); ``ValueError`` naming ``what``
    for anything that is not numbers (None, text, objects, ragged lists: numpy would make some of them NaN)."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raw = None
    if raw is None or raw.dtype.kind not in "biuf":
        raise ValueError(f"{what} must be numbers, got {type(value).__name__} {_short(value)}")
    if dtype is None or raw.dtype == dtype:
        return raw
    with np.errstate(invalid="ignore", over="ignore"):  # a signalling NaN (garbage) widened to float64
        return raw.astype(dtype, copy=False)


def check_imu(name: str, k: int, gyro, accel, mag) -> np.ndarray:
    """``(k, 3, 3)``: gyro, accelerometer and magnetometer of ``k`` samples (each ``(k, 3)``, or ``(3,)`` for one)."""
    imu = np.empty((k, 3, 3))
    for i, (label, value) in enumerate((("gyro", gyro), ("accel", accel), ("mag", mag))):
        v = check_numbers(value, f"{name} {label}")
        if v.shape != (k, 3) and not (k == 1 and v.shape == (3,)):
            raise ValueError(
                f"{name} {label} must be ({k}, 3) like the timestamps{' or (3,)' if k == 1 else ''}, got shape {v.shape}"
            )
        imu[:, i] = v.reshape(k, 3)
    return imu


def check_depth_pose(pose, max_distance_mm: float) -> DepthPose:
    """A depth pose with the tracker's shapes (``ValueError`` otherwise); non-finite confidences are 0, and
    non-finite joints or joints further than ``max_distance_mm`` from the camera are no hand."""
    try:
        joints, confidence, found = pose.joints, pose.confidence, np.asarray(pose.hand_found)
    except AttributeError:
        raise ValueError(
            f"push_depth pose must be a DepthPose (joints, confidence, hand_found), got {type(pose).__name__}"
        ) from None
    if found.size != 1:
        raise ValueError(f"depth pose hand_found must be one bool, got shape {found.shape}")
    joints = check_numbers(joints, "depth pose joints")
    confidence = check_numbers(confidence, "depth pose confidence")
    if joints.shape != (cv.N_HD_JOINTS, 3) or confidence.shape != (cv.N_HD_JOINTS,):
        raise ValueError(
            f"depth pose must have joints ({cv.N_HD_JOINTS}, 3) mm and confidence ({cv.N_HD_JOINTS},), "
            f"got {joints.shape} and {confidence.shape}"
        )
    network = getattr(pose, "network_joints", None)
    if network is not None:
        network = check_numbers(network, "depth pose network_joints")
        if network.shape != (cv.N_HD_JOINTS, 3):
            raise ValueError(f"depth pose network_joints must be ({cv.N_HD_JOINTS}, 3) mm or None, got {network.shape}")
    sure = np.isfinite(confidence)
    with np.errstate(invalid="ignore"):
        plausible = bool(found) and bool(np.all(np.abs(joints) <= max_distance_mm))  # False for NaN
    if plausible and sure.all() and isinstance(pose, DepthPose):
        return pose
    if not plausible:
        return DepthPose.not_found(getattr(pose, "reason", "") or "no hand: joints missing or out of the camera's range")
    timings = dict(getattr(pose, "timings", {}) or {})
    return DepthPose(joints, np.where(sure, confidence, 0.0), True, timings, network_joints=network)


def _same(a: np.ndarray, b) -> np.ndarray:
    """Elementwise bit-for-bit equality, NaN equal to NaN."""
    if a.dtype.kind != "f":
        return a == b
    return (a == b) | (np.isnan(a) & np.isnan(b))


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
