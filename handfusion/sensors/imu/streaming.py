"""One IMU's orientation, causally: samples pushed one at a time (or in chunks), queried live.

:func:`.ahrs.track_orientations` is offline: its hard-iron fit and its second pass, seeded with
the learnt gyro offset, use the whole session.  :class:`OrientationFilter` does the same on a
start-up window and then goes on sample by sample:

1. The samples of the first ``init_s`` seconds (from the first valid sample) are buffered; the
   filter is not :attr:`~OrientationFilter.ready` and every query gets confidence 0.
2. The first sample at or after ``first valid time + init_s`` triggers the offline processing of
   the window (the samples before it): hard iron fitted on the window, first pass, gyro-offset
   seed, second pass from the window's start.  The window's orientations become the history.
3. That pass's AHRS (:mod:`.methods`, with its learnt gyro bias) is kept and updated with every later sample,
   exactly as the offline pass would have gone on over a longer session (same gaps, restarts and
   sample periods); the hard iron and the sample rate stay those of the window.

So the result depends only on the samples, never on how they were chunked: any chunking of the
same samples gives bit-identical rotations and confidences.  A sample's orientation, once
processed, never changes.  :meth:`~OrientationFilter.at` is :meth:`.ahrs.OrientationTrack.at` over
the processed samples (confidence 0 beyond the last one by more than half of the window's median
sample period).

Accuracy: the hard iron comes from ``init_s`` seconds of motion rather than the session, which
mostly shifts the heading by a constant (calibration absorbs it); an IMU that hardly turns in its
window (an upper arm) is the worst, and a longer ``init_s`` gets closer to the offline fit
(figures in ``docs/fusion.md``).

Cost: a :meth:`~OrientationFilter.push` is constant time per sample (chunks are cheaper per
sample); the window's processing (two passes and the hard-iron fit) happens in the push that
completes it; :meth:`at` does not grow with the length of the history (figures in the README).

:class:`OrientationFilter` has the attributes :func:`.arm.estimate_arm` and
:func:`.calibration.calibrate_arm` read from an :class:`~.ahrs.OrientationTrack` (``name``,
``at``, ``timestamps``, ``issues``, ``max_gap_s``, ``len``), so a ``{segment: OrientationFilter}``
(:func:`filters_for_segments`) can be passed to them as it is; :meth:`~OrientationFilter.track`
(or :func:`as_tracks`) takes an :class:`~.ahrs.OrientationTrack` snapshot.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

from ...hand.rotations import matrix_from_quaternion
from ...wearable import SEGMENTS
from ._geometry import runs, slerp_at
from .ahrs import (
    AhrsConfig,
    OrientationTrack,
    _confidence,
    _filter_rows,
    _issue_messages,
    _issues,
    _min_rejection_run,
    _PassState,
    _settled_after_restart,
    _track,
)
from .hard_iron import HardIronFit

_NO_HARD_IRON = HardIronFit(np.zeros(3), math.nan, 0, False)
_DEFAULT_CONFIG = AhrsConfig()


class _Runs:
    """The runs ``[start, stop)`` of a boolean per-sample flag, extended as samples arrive; each run
    also keeps the times of its first and last sample (``[start, stop, t_first, t_last]``), so it can
    be described after its samples are forgotten."""

    def __init__(self):
        self.spans: list[list] = []
        self.count = 0
        self.upto = 0

    def extend(self, mask: np.ndarray, t: np.ndarray) -> bool:
        """Add the flags of samples ``upto..upto + len(mask)`` at times ``t``; whether any run changed."""
        offset, self.upto = self.upto, self.upto + len(mask)
        new = runs(mask)
        if not new:
            return False
        for a, b in new:
            self.count += b - a
            if a == 0 and self.spans and self.spans[-1][1] == offset:
                self.spans[-1][1], self.spans[-1][3] = offset + b, float(t[b - 1])
            else:
                self.spans.append([offset + a, offset + b, float(t[a]), float(t[b - 1])])
        return True


def _describe(spans, limit: int = 3) -> str:
    """:func:`._geometry.describe_runs` of the runs ``spans``."""
    text = ", ".join(f"{s[2]:.2f}-{s[3]:.2f} s" for s in spans[:limit])
    return text + (f" and {len(spans) - limit} more" if len(spans) > limit else "")


def _steps(a: np.ndarray, before: float) -> np.ndarray:
    """``np.diff(a, prepend=before)`` for ``a (k,)``, without its concatenation (a packet's path)."""
    out = np.empty(len(a))
    out[0], out[1:] = a[0] - before, a[1:] - a[:-1]
    return out


def _read_only(a: np.ndarray) -> np.ndarray:
    a = a.view()
    a.flags.writeable = False
    return a


class OrientationFilter:
    """One IMU's causal orientation (module docstring).

    Args:
        name: the IMU's name (``"hand"``, ...), used in messages and :attr:`issues`.
        config: :class:`~.ahrs.AhrsConfig`.
        init_s: seconds of samples buffered for the start-up window (> 0).

    Attributes (what :class:`~.ahrs.OrientationTrack` has, over the processed samples):
    ``name``, ``max_gap_s``, :attr:`timestamps`, :attr:`rotations`, :attr:`confidence`,
    :attr:`magnetometer_ignored`, :attr:`gyro_offset`, :attr:`hard_iron`, :attr:`issues`,
    ``len()``.  The arrays are read-only views of the history and stay valid after later pushes.
    """

    def __init__(self, name: str, config: AhrsConfig = _DEFAULT_CONFIG, init_s: float = 10.0):
        init_s = float(init_s)
        if not (math.isfinite(init_s) and init_s > 0):
            raise ValueError(f"{name} IMU: init_s must be a positive number of seconds, got {init_s!r}")
        self.name = name
        self.config = config
        self.init_s = init_s
        self.max_gap_s = config.max_gap_s
        self._last_pushed = -math.inf
        # Start-up buffer (raw samples) until the window is complete.
        self._first_valid: float | None = None
        self._pending = 0
        self._p_t = np.empty(0)
        self._p_imu = np.empty((0, 3, 3))  # gyro, accel, mag
        # History of the processed samples, in arrays with spare capacity.
        self._n = 0
        # Rotation matrices are converted from the quaternions when asked for.
        self._rot_n = 0
        self._t = np.empty(0)
        self._q = np.empty((0, 4))
        self._rot = np.empty((0, 3, 3))
        self._conf = np.empty(0)
        self._ignored = np.empty(0, bool)
        self._valid = np.empty(0, bool)
        self._mag_ok = np.empty(0, bool)
        # Set by the window.
        self._state: _PassState | None = None
        self._ready_since = math.inf
        self._hard = _NO_HARD_IRON
        self._rate = math.nan
        self._period = math.nan
        self._restarts: list[tuple[float, float]] = []
        # Confidence by (valid, startup, magnetometer ok, heading doubtful, settled after a restart),
        # as the offline code gives it.
        flags = np.array(np.meshgrid(*[[False, True]] * 5, indexing="ij")).reshape(5, 32)
        self._conf_table = _confidence(flags[0], flags[1], flags[2], flags[3], config, flags[4]).reshape((2,) * 5).tolist()
        # Runs of invalid samples, of a missing magnetometer and of a rejected one.
        self._runs = (_Runs(), _Runs(), _Runs())
        self._forgotten = 0  # processed samples dropped by forget_before
        self._issues_at = -1  # samples processed (ever) when the issues were last brought up to date
        self._restarts_described = -1
        self._issues: tuple[str, ...] = ()

    # ------------------------------------------------------------------ state

    @property
    def ready(self) -> bool:
        """Whether the start-up window has been processed (before that, confidence 0 everywhere)."""
        return self._state is not None

    @property
    def ready_since(self) -> float:
        """s, the time of the sample that completed the start-up window (inf before): a reader at an
        earlier time must not take the filter as :attr:`ready` (the window is processed as a whole,
        so its orientations depend on that sample)."""
        return self._ready_since

    @property
    def latest_time(self) -> float | None:
        """s, the last processed sample's time (None before :attr:`ready`)."""
        return float(self._t[self._n - 1]) if self._n else None

    def __len__(self) -> int:
        return self._n

    def __repr__(self) -> str:
        span = f"{self._t[0]:.2f}-{self._t[self._n - 1]:.2f} s" if self._n else "none processed"
        return f"OrientationFilter({self.name!r}, {self._n} samples, {span}, ready={self.ready})"

    @property
    def timestamps(self) -> np.ndarray:
        """``(n,)`` s of the processed samples."""
        return _read_only(self._t[: self._n])

    @property
    def rotations(self) -> np.ndarray:
        """``(n, 3, 3)`` sensor-to-earth (NWU); held values where confidence is 0."""
        self._convert()
        return _read_only(self._rot[: self._n])

    @property
    def confidence(self) -> np.ndarray:
        """``(n,)`` as :attr:`.ahrs.OrientationTrack.confidence`."""
        return _read_only(self._conf[: self._n])

    @property
    def magnetometer_ignored(self) -> np.ndarray:
        """``(n,)`` bool, the filter rejected the magnetometer."""
        return _read_only(self._ignored[: self._n])

    @property
    def gyro_offset(self) -> np.ndarray:
        """``(3,)`` rad/s, the gyro bias learnt so far."""
        return self._state.ahrs.gyro_bias if self._state is not None else np.zeros(3)

    @property
    def hard_iron(self) -> HardIronFit:
        """The hard iron fitted on the start-up window (zero before it)."""
        return self._hard

    # ------------------------------------------------------------------ input

    def push(self, timestamps, gyro, accel, mag) -> None:
        """Add samples: ``timestamps (k,)`` s, ``gyro``, ``accel``, ``mag`` ``(k, 3)`` (rad/s, m/s^2, uT),
        or one sample as a scalar time and ``(3,)`` arrays.

        Timestamps must be finite and increase strictly, also across calls (ValueError naming the
        IMU and the time otherwise; the filter is then left as it was).  NaN or inf gyro or
        accelerometer values make a sample invalid (confidence 0), a NaN or inf magnetometer a
        sample without it, as in :func:`.ahrs.track_orientations`.
        """
        t, imu = self._checked(timestamps, gyro, accel, mag)
        if self._state is None:
            t, imu = self._start(t, imu)
            if not len(t):
                return
        if len(t) == 1:
            self._advance_one(float(t[0]), imu[0])
        else:
            self._advance(t, imu)

    def _checked(self, timestamps, gyro, accel, mag) -> tuple[np.ndarray, np.ndarray]:
        """``t (k,)`` and ``imu (k, 3, 3)`` (gyro, accel, mag) float64, or ValueError."""
        t = np.asarray(timestamps, float)
        # One sample, the common case live: checked with less numpy.  Anything unusual (ragged,
        # not numbers, out of order) goes on to the general checks, which say what is wrong.
        if t.shape in ((), (1,)):
            try:
                imu = np.array((gyro, accel, mag), float)
            except (TypeError, ValueError):
                imu = np.empty(0)
            if imu.shape in ((3, 3), (3, 1, 3)):
                when = float(t.reshape(()))
                if math.isfinite(when) and when > self._last_pushed:
                    self._last_pushed = when
                    return t.reshape(1), imu.reshape(1, 3, 3)
        single = t.ndim == 0
        t = t.reshape(-1) if single else t
        if t.ndim != 1 or len(t) == 0:
            raise ValueError(f"{self.name} IMU: timestamps must be a time or (k,) times with k >= 1, got shape {t.shape}")
        k = len(t)
        imu = np.empty((k, 3, 3))
        for i, (label, value) in enumerate((("gyro", gyro), ("accel", accel), ("mag", mag))):
            value = np.asarray(value, float)
            if value.shape != (k, 3) and not (k == 1 and value.shape == (3,)):
                raise ValueError(f"{self.name} IMU: {label} must be ({k}, 3) like the timestamps, got shape {value.shape}")
            imu[:, i] = value
        if not np.isfinite(t).all():
            bad = t[~np.isfinite(t)][0]
            raise ValueError(f"{self.name} IMU: timestamps must be finite, got {bad}")
        if t[0] <= self._last_pushed or (k > 1 and not (t[1:] > t[:-1]).all()):
            steps = np.diff(t, prepend=self._last_pushed) <= 0
            j = int(np.argmax(steps))
            before = self._last_pushed if j == 0 else float(t[j - 1])
            raise ValueError(
                f"{self.name} IMU: samples must come in strictly increasing time; got {float(t[j])!r} s after {before!r} s"
            )
        self._last_pushed = float(t[-1])
        return t, imu

    def _start(self, t: np.ndarray, imu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Buffer the start-up window; process it once complete.  Returns the samples after it."""
        if self._first_valid is None:
            valid = np.isfinite(imu[:, :2]).all(axis=(1, 2))
            if valid.any():
                self._first_valid = float(t[np.argmax(valid)])
        k = len(t)
        cut = k if self._first_valid is None else int(np.searchsorted(t, self._first_valid + self.init_s, side="left"))
        n, need = self._pending, self._pending + cut
        if need > len(self._p_t):
            capacity = max(need, 2 * len(self._p_t), 256)
            self._p_t = np.concatenate([self._p_t[:n], np.empty(capacity - n)])
            self._p_imu = np.concatenate([self._p_imu[:n], np.empty((capacity - n, 3, 3))])
        self._p_t[n:need] = t[:cut]
        self._p_imu[n:need] = imu[:cut]
        self._pending = need
        if cut < k:  # the window is complete
            self._ready_since = float(t[cut])
            self._process_window()
        return t[cut:], imu[cut:]

    def _process_window(self) -> None:
        n = self._pending
        t, imu = self._p_t[:n].copy(), self._p_imu[:n]
        gyro, accel, mag = (np.ascontiguousarray(imu[:, i]) for i in range(3))
        valid = np.isfinite(gyro).all(1) & np.isfinite(accel).all(1)
        mag_ok = np.isfinite(mag).all(1) & valid
        off = _track(gyro, accel, mag, t, np.ones(n, bool), valid, mag_ok, self.config, self.name)
        self._state, self._hard, self._rate, self._period = (
            off.state,
            off.track.hard_iron,
            off.rate,
            off.period,
        )
        self._restarts = list(off.restarts)
        self._p_t, self._p_imu, self._pending = np.empty(0), np.empty((0, 3, 3)), 0
        track = off.track
        self._append(t, off.quats, track.confidence, track.magnetometer_ignored, valid, mag_ok)
        self._rot[:n] = track.rotations
        self._rot_n = n

    def _advance_one(self, t: float, sample: np.ndarray) -> None:
        """:meth:`_advance` for one sample (``sample (3, 3)``: gyro, accel, mag), with less numpy."""
        config, state, n = self.config, self._state, self._n
        gyro, accel, mag = sample
        finite = np.isfinite(sample).all(axis=1).tolist()
        valid = finite[0] and finite[1]
        mag_ok = valid and finite[2]
        startup = True
        ignored = doubtful = False
        if n == len(self._t):
            self._reserve(1)
        if valid:
            ahrs = state.ahrs
            dt = t - state.last_time
            if dt > config.max_gap_s:
                self._restarts.append((state.last_time, dt))
                ahrs.restart()
                dt = self._period
            self._q[n], startup, ignored, doubtful = ahrs.step(
                gyro, accel, mag - self._hard.correction if mag_ok and config.use_magnetometer else None, dt
            )
            state.last_time = t
        else:
            self._q[n] = self._q[n - 1]
        self._t[n] = t
        # _settled_after_restart for one sample: the latest restart is the one before it.
        settled = startup and bool(self._restarts) and t - sum(self._restarts[-1]) >= config.restart_settle_s
        self._conf[n] = self._conf_table[valid][startup][mag_ok][doubtful][settled]
        self._ignored[n] = ignored
        self._valid[n] = valid
        self._mag_ok[n] = mag_ok
        self._n = n + 1

    def _advance(self, t: np.ndarray, imu: np.ndarray) -> None:
        """Continue the filter over samples after the window (see :func:`.ahrs._run_filter`)."""
        config, state, period = self.config, self._state, self._period
        gyro, accel, mag = imu[:, 0], imu[:, 1], imu[:, 2]
        valid = np.isfinite(gyro).all(1) & np.isfinite(accel).all(1)
        mag_ok = np.isfinite(mag).all(1) & valid
        k = len(t)
        held_q = self._q[self._n - 1]
        startup = np.ones(k, bool)
        ignored = np.zeros(k, bool)
        doubtful = np.zeros(k, bool)
        idx = np.flatnonzero(valid)
        if len(idx):
            mag_c = np.ascontiguousarray(np.where(mag_ok[:, None], mag - self._hard.correction, 0.0))
            tv = t[idx]
            dt = _steps(tv, state.last_time)
            restart = dt > config.max_gap_s
            if restart.any():
                for i in np.flatnonzero(restart).tolist():
                    before = float(tv[i - 1]) if i else state.last_time
                    self._restarts.append((before, float(tv[i] - before)))
            dt = np.where(restart, period, dt)
            with_mag = mag_ok[idx] if config.use_magnetometer else np.zeros(len(idx), bool)
            quats, startup[idx], ignored[idx], doubtful[idx] = _filter_rows(
                state.ahrs, idx, with_mag, restart, dt, np.ascontiguousarray(gyro), np.ascontiguousarray(accel), mag_c
            )
            state.last_time = float(tv[-1])
            held = np.maximum.accumulate(np.where(valid, np.cumsum(valid) - 1, -1))
            q = np.where(held[:, None] >= 0, quats[np.maximum(held, 0)], held_q)
        else:
            q = np.broadcast_to(held_q, (k, 4))
        conf = _confidence(valid, startup, mag_ok, doubtful, config, _settled_after_restart(t, startup, self._restarts, config))
        self._append(t, q, conf, ignored, valid, mag_ok)

    def _append(self, t, q, conf, ignored, valid, mag_ok) -> None:
        n, k = self._n, len(t)
        if n + k > len(self._t):
            self._reserve(k)
        self._t[n : n + k] = t
        self._q[n : n + k] = q
        self._conf[n : n + k] = conf
        self._ignored[n : n + k] = ignored
        self._valid[n : n + k] = valid
        self._mag_ok[n : n + k] = mag_ok
        self._n = n + k

    def _reserve(self, k: int) -> None:
        """Room for ``k`` more samples in the history (capacity doubling)."""
        n = self._n
        capacity = max(n + k, 2 * len(self._t), 1024)
        for name in ("_t", "_q", "_rot", "_conf", "_ignored", "_valid", "_mag_ok"):
            old = getattr(self, name)
            new = np.empty((capacity,) + old.shape[1:], old.dtype)
            new[:n] = old[:n]
            setattr(self, name, new)

    def _convert(self) -> None:
        """Rotation matrices for the quaternions not converted yet."""
        if self._rot_n < self._n:
            self._rot[self._rot_n : self._n] = matrix_from_quaternion(self._q[self._rot_n : self._n])
            self._rot_n = self._n

    def last_restart_at(self, t: float) -> float:
        """s, the time the filter last restarted (after a gap) at or before ``t`` s; -inf if it never did."""
        for before, gap in reversed(self._restarts):
            if before + gap <= t:
                return before + gap
        return -math.inf

    # ------------------------------------------------------------------ output

    def last_at(self, t: float) -> tuple[float, np.ndarray, float] | None:
        """The last processed sample at or before ``t`` s (the first one if all are later): its time
        (s), ``(3, 3)`` sensor-to-earth rotation and confidence; None without samples.  One sample's
        read, without the views :attr:`timestamps` and :attr:`rotations` make (a tick's path)."""
        n = self._n
        if n == 0:
            return None
        k = max(int(self._t[:n].searchsorted(t, side="right")) - 1, 0)
        if self._rot_n <= k:
            self._convert()
        return float(self._t[k]), self._rot[k].copy(), float(self._conf[k])

    def at(self, timestamps) -> tuple[np.ndarray, np.ndarray]:
        """``(m, 3, 3)`` sensor-to-earth rotations and ``(m,)`` confidence at ``timestamps (m,)`` s.

        As :meth:`.ahrs.OrientationTrack.at` over the processed samples: geodesic interpolation,
        confidence 0 across gaps longer than ``max_gap_s``, next to samples of confidence 0, and
        beyond the processed samples by more than half the window's median sample period (the
        track's own median there, which is the same for a regular stream); everything confidence
        0 before :attr:`ready`.
        """
        q = np.atleast_1d(np.asarray(timestamps, float))
        n = self._n
        if n == 0:
            return np.broadcast_to(np.eye(3), (len(q), 3, 3)).copy(), np.zeros(len(q))
        self._convert()
        t = self._t[:n]
        rot, i, j = slerp_at(t, self._rot[:n], q)
        half = 0.5 * self._period if n > 1 else 0.0
        conf = np.minimum(self._conf[i], self._conf[j])
        inside = (q >= t[0] - half) & (q <= t[-1] + half) & (t[j] - t[i] <= self.max_gap_s) & np.isfinite(q)
        return rot, np.where(inside, conf, 0.0)

    @property
    def issues(self) -> tuple[str, ...]:
        """Problems so far, each naming the IMU (as :attr:`.ahrs.OrientationTrack.issues`; kept up to
        date as samples arrive, at a cost that grows with the new samples only)."""
        if self._state is None:
            if self._pending == 0:
                return (f"{self.name} IMU: no samples yet",)
            if self._first_valid is None:
                return (
                    (
                        f"{self.name} IMU: {self._pending} samples so far, none valid (NaN or inf "
                        "gyro/accelerometer); confidence 0"
                    ),
                )
            until = self._first_valid + self.init_s
            return (
                (
                    f"{self.name} IMU: starting up ({self.init_s:g} s of samples for the hard-iron "
                    f"fit); confidence 0 until {until:.2f} s"
                ),
            )
        n, done = self._n, self._n + self._forgotten  # samples processed, ever
        if self._issues_at == done:
            return self._issues
        invalid, missing, rejected = self._runs
        a = invalid.upto - self._forgotten
        t = self._t[a:n]
        changed = invalid.extend(~self._valid[a:n], t)
        changed |= missing.extend(self._valid[a:n] & ~self._mag_ok[a:n], t)
        changed |= rejected.extend(self._ignored[a:n], t)
        if changed or len(self._restarts) != self._restarts_described:
            long = [s for s in rejected.spans if s[1] - s[0] >= _min_rejection_run(self._rate)]
            self._issues = tuple(
                _issue_messages(
                    self.name,
                    self.config,
                    invalid.count,
                    _describe(invalid.spans),
                    missing.count,
                    _describe(missing.spans),
                    self._hard,
                    self._restarts,
                    _describe(long) if long else "",
                )
            )
            self._restarts_described = len(self._restarts)
        self._issues_at = done
        return self._issues

    def forget_before(self, t: float) -> int:
        """Let the processed samples before ``t`` s go (what a long session no longer needs), so the
        history stays bounded: they are dropped once they are at least half of it (so the copying
        costs O(1) per sample), into fresh arrays (views taken earlier stay valid).  Queries at or after
        ``t`` are unchanged, and :attr:`issues` still names problems among them.  Returns how many
        samples were dropped now."""
        if self._state is None or not self._n:
            return 0
        m = min(int(np.searchsorted(self._t[: self._n], t, side="left")), self._n - 1)
        keep = self._n - m
        if m < max(keep, 1024):
            return 0
        self.issues  # noqa: B018 - bring the runs' descriptions up to date before their samples go
        self._convert()
        capacity = max(2 * keep, 1024)
        for name in ("_t", "_q", "_rot", "_conf", "_ignored", "_valid", "_mag_ok"):
            old = getattr(self, name)
            new = np.empty((capacity,) + old.shape[1:], old.dtype)
            new[:keep] = old[m : self._n]
            setattr(self, name, new)
        self._n, self._rot_n, self._forgotten = keep, keep, self._forgotten + m
        return m

    def track(self) -> OrientationTrack:
        """An :class:`~.ahrs.OrientationTrack` snapshot of the processed samples (copies)."""
        if self._state is None:
            return OrientationTrack(
                self.name,
                np.zeros(0),
                np.zeros((0, 3, 3)),
                np.zeros(0),
                np.zeros(0, bool),
                np.zeros(3),
                _NO_HARD_IRON,
                self.max_gap_s,
                self.issues,
            )
        n = self._n
        t, valid, mag_ok, ignored = (a[:n].copy() for a in (self._t, self._valid, self._mag_ok, self._ignored))
        issues = (
            self.issues
            if self._forgotten
            else tuple(
                _issues(
                    self.name,
                    self.config,
                    t,
                    valid,
                    mag_ok,
                    self._hard,
                    self._restarts,
                    ignored,
                    self._rate,
                )
            )
        )
        return OrientationTrack(
            self.name,
            t,
            self.rotations.copy(),
            self._conf[:n].copy(),
            ignored,
            self.gyro_offset,
            self._hard,
            self.max_gap_s,
            issues,
        )


def filters_for_segments(
    config: AhrsConfig = _DEFAULT_CONFIG,
    init_s: float = 10.0,
    segments: Iterable[str] = SEGMENTS,
) -> dict[str, OrientationFilter]:
    """``{segment: OrientationFilter}``, one per IMU (``hand``, ``forearm``, ``upper_arm``), named by segment."""
    return {segment: OrientationFilter(segment, config, init_s) for segment in segments}


def as_tracks(filters: Mapping[str, OrientationFilter]) -> dict[str, OrientationTrack]:
    """``{segment: OrientationTrack}`` snapshots of ``filters`` (:meth:`OrientationFilter.track`)."""
    return {segment: f.track() for segment, f in filters.items()}
