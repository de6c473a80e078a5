"""Orientation of one IMU from its gyroscope, accelerometer and magnetometer.

Per IMU, in this order:

1. **Hard iron** (:func:`fit_hard_iron`): the magnetometer reads the Earth's field plus a constant
   offset in the sensor frame (the glove's electronics: 15 uT per axis in the simulator, as large
   as the horizontal field itself, so skipping it costs tens of degrees of heading).  A field fixed
   in the world obeys ``m_{k+L} - h = R_rel (m_k - h)`` with ``R_rel`` the gyro-integrated
   rotation over the lag, which is linear in ``h``: least squares over the session, Huber
   weights against disturbances, shrunk towards zero in directions the motion hardly turned
   about, left at zero for an IMU that never turned (soft iron is not modelled).  The fit is
   applied only where it makes the field a consistent sphere of the Earth's magnitude
   (:attr:`HardIronFit.accepted`), so an already calibrated magnetometer is left as it reads.
2. **AHRS** (``AhrsConfig.method``, :mod:`.methods`): VQF by default, with its own gyro-bias
   estimation and magnetic disturbance rejection; or imufusion's ``Ahrs`` with its acceleration and
   magnetic rejection and its ``Bias`` learning the gyro's zero-rate offset at rest.  On BROAD's
   real trials VQF is the more accurate by far (``handfusion benchmark-imu``, README).
3. **Gyro offset, second pass** (``refine_gyro_offset``): the session is filtered a second time
   from the start with the gyro's mean excess over the first pass's own rates (imufusion: the
   offset it learnt while still, where it kept still), so the start is not left to drift while
   the bias is learnt.

Invalid samples (NaN / inf gyro or accelerometer) are skipped and get confidence 0; a missing
magnetometer sample falls back to gyro + accelerometer (6D; confidence half, the heading from the
gyro), as does a magnetometer the filter rejects as disturbed; a gap longer than ``max_gap_s``
restarts the filter: its start-up (3 s) has confidence 0, after a restart only for its first
``restart_settle_s``, then half.  Each of these is named in :attr:`OrientationTrack.issues`.
The filter is sequential; VQF's batch loop runs in C++, imufusion's is a Python loop over samples
(about 3 us per sample and pass); everything around it is vectorised.

Accuracy in the simulator: the accelerometer's offsets (20 mg) and the gyro's tilt each filter by
a degree or two, which the 60 deg inclination turns into 1-7 deg of constant heading error; the
part that varies with time is under 1 deg.  Calibration absorbs the constant part.

The hard-iron fit of step 1 lives in :mod:`.hard_iron` (its names stay importable from here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ...hand.rotations import matrix_from_quaternion, rotvec_from_matrix
from ._geometry import describe_runs, runs, slerp_at
from .hard_iron import EARTH_FIELD_RANGE_UT, HardIronFit, fit_hard_iron
from .methods import DEFAULT_METHOD, METHODS, make_ahrs

#: Sample periods an AHRS is run at (s, 10 kHz to 1 Hz).  Timestamps whose median spacing lies
#: outside (nearly coincident stamps, a clock in the wrong unit) run it at the nearer bound: at the
#: spacing itself its windows would be sized by a rate of 1e189 Hz or 1e-6 Hz.
PERIOD_RANGE_S = (1e-4, 1.0)


@dataclass(frozen=True)
class AhrsConfig:
    """Settings of one IMU's orientation filter (SI units; degrees where imufusion thinks in them).

    ``method``: the AHRS (:data:`.methods.METHODS`: ``"vqf"``, the default, or ``"imufusion"``);
    ``gain``, ``*_rejection*``, ``stationary_*``: imufusion's settings (VQF runs with its defaults;
    ``magnetic_rejection_deg`` 0 turns its disturbance rejection off).
    ``gain``: imufusion's complementary-filter gain (0.5: its recommended default).
    ``*_rejection_deg``: how far the accelerometer's / magnetometer's vector may disagree with the
    filter before it is ignored; ``rejection_timeout_s``: how long before it is trusted again.
    ``gyro_offset``: learn the gyro's bias (VQF: at rest and in motion; imufusion: while still,
    ``stationary_*``); with ``refine_gyro_offset`` filter twice (module docstring).
    ``fit_hard_iron``: estimate the magnetometer's hard iron from the samples themselves.
    ``max_gap_s``: a longer gap between valid samples restarts the filter; ``restart_settle_s``
    after a restart its orientation counts again, at half confidence until its start-up (3 s of
    high gain) ends: the high gain has turned it to gravity and the field by then (within 1-6 deg
    on a simulated session, 0.5 s after).
    """

    method: str = DEFAULT_METHOD
    gain: float = 0.5
    acceleration_rejection_deg: float = 10.0
    magnetic_rejection_deg: float = 10.0
    rejection_timeout_s: float = 10.0
    gyro_range_rad_s: float = math.radians(2000.0)
    use_magnetometer: bool = True
    gyro_offset: bool = True
    refine_gyro_offset: bool = True
    stationary_threshold_rad_s: float = math.radians(3.0)
    stationary_period_s: float = 3.0
    fit_hard_iron: bool = True
    hard_iron_lag_s: float = 0.5
    max_gap_s: float = 0.25
    restart_settle_s: float = 0.75

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"AhrsConfig.method must be one of {', '.join(METHODS)}, got {self.method!r}")
        for name in (
            "gain",
            "rejection_timeout_s",
            "stationary_period_s",
            "hard_iron_lag_s",
            "max_gap_s",
            "restart_settle_s",
            "stationary_threshold_rad_s",
            "gyro_range_rad_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"AhrsConfig.{name} must be a positive number, got {value!r}")
        for name in ("acceleration_rejection_deg", "magnetic_rejection_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value <= 180):
                raise ValueError(f"AhrsConfig.{name} must be in [0, 180] degrees (0 disables), got {value!r}")


def _as_arrays(samples) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``gyro``, ``accel``, ``mag`` as float64 ``(n, 3)`` from attributes or keys."""
    out = []
    for name in ("gyro", "accel", "mag"):
        try:
            value = getattr(samples, name) if hasattr(samples, name) else samples[name]
        except (KeyError, TypeError, IndexError):
            raise ValueError(f"IMU samples need 'gyro', 'accel' and 'mag' (n, 3) arrays; {name!r} is missing") from None
        value = np.asarray(value, float)
        if value.ndim != 2 or value.shape[1] != 3:
            raise ValueError(f"IMU samples' {name} must be (n, 3), got shape {value.shape}")
        out.append(value)
    if not out[0].shape == out[1].shape == out[2].shape:
        raise ValueError(f"IMU gyro, accel and mag must have the same length, got {[len(v) for v in out]}")
    return out[0], out[1], out[2]


@dataclass(frozen=True, eq=False)
class OrientationTrack:
    """One IMU's orientation over time.

    Attributes:
        name: which IMU (e.g. ``"forearm"``), used in messages.
        timestamps: ``(n,)`` s.
        rotations: ``(n, 3, 3)`` sensor-to-earth (NWU, :mod:`.frames`); held values where confidence is 0.
        confidence: ``(n,)`` in [0, 1]: 0 for invalid samples and filter start-up (after a restart
            its first ``restart_settle_s``, then half), 0.5 where the magnetometer sample was missing
            (heading from the gyro), 1 otherwise.
        magnetometer_ignored: ``(n,)`` bool, the filter rejected the magnetometer (disturbance).
        gyro_offset: ``(3,)`` rad/s, the offset learnt by the end.
        hard_iron: :class:`HardIronFit` (zero offset when not fitted).
        max_gap_s: interpolation does not bridge longer gaps.
        issues: human-readable problems, each naming the IMU.
    """

    name: str
    timestamps: np.ndarray
    rotations: np.ndarray
    confidence: np.ndarray
    magnetometer_ignored: np.ndarray
    gyro_offset: np.ndarray
    hard_iron: HardIronFit
    max_gap_s: float = 0.25
    issues: tuple[str, ...] = field(default=())

    @classmethod
    def missing(cls, name: str, reason: str) -> OrientationTrack:
        """A track for an IMU that delivered nothing: every query gets confidence 0."""
        return cls(
            name,
            np.zeros(0),
            np.zeros((0, 3, 3)),
            np.zeros(0),
            np.zeros(0, bool),
            np.zeros(3),
            HardIronFit(np.zeros(3), math.nan, 0, False),
            issues=(f"{name} IMU: {reason}",),
        )

    def __len__(self) -> int:
        return len(self.timestamps)

    def at(self, timestamps) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated ``(m, 3, 3)`` sensor-to-earth rotations and ``(m,)`` confidence at ``timestamps (m,)`` s.

        Confidence is 0 beyond the stream's ends (by more than half a sample), across gaps longer
        than ``max_gap_s`` and next to samples of confidence 0; rotations there are the nearest held
        value (identity for a track without samples), so they are always finite.
        """
        q = np.atleast_1d(np.asarray(timestamps, float))
        if len(self) == 0:
            return np.broadcast_to(np.eye(3), (len(q), 3, 3)).copy(), np.zeros(len(q))
        rot, i, j = slerp_at(self.timestamps, self.rotations, q)
        t = self.timestamps
        half = 0.5 * (float(np.median(np.diff(t))) if len(t) > 1 else 0.0)
        conf = np.minimum(self.confidence[i], self.confidence[j])
        inside = (q >= t[0] - half) & (q <= t[-1] + half) & (t[j] - t[i] <= self.max_gap_s) & np.isfinite(q)
        return rot, np.where(inside, conf, 0.0)


def _method(config: AhrsConfig, rate_hz: float):
    """A fresh AHRS of ``config.method`` at ``rate_hz`` (:mod:`.methods`)."""
    if config.method == "vqf":
        return make_ahrs(
            "vqf",
            rate_hz,
            use_magnetometer=config.use_magnetometer,
            motionBiasEstEnabled=config.gyro_offset,
            restBiasEstEnabled=config.gyro_offset,
            magDistRejectionEnabled=config.magnetic_rejection_deg > 0,
        )
    return make_ahrs(
        "imufusion",
        rate_hz,
        use_magnetometer=config.use_magnetometer,
        gain=config.gain,
        acceleration_rejection_deg=config.acceleration_rejection_deg,
        magnetic_rejection_deg=config.magnetic_rejection_deg,
        rejection_timeout_s=config.rejection_timeout_s,
        gyro_range_rad_s=config.gyro_range_rad_s,
        gyro_offset=config.gyro_offset,
        stationary_threshold_rad_s=config.stationary_threshold_rad_s,
        stationary_period_s=config.stationary_period_s,
    )


def _drop_short_runs(mask: np.ndarray, min_length: int) -> np.ndarray:
    out = np.zeros_like(mask)
    for a, b in runs(mask):
        if b - a >= min_length:
            out[a:b] = True
    return out


def _offset_from_rates(quats, t, gyro, usable, min_samples: int = 500) -> np.ndarray:
    """``(3,)`` rad/s: the gyro's mean excess over the filter's own body rates on ``usable`` samples.

    The filter stays within a few degrees of the truth, so over a session its rates average to the
    true ones and the excess is the offset (its error is the change in the filter's error over the
    session divided by its length: about 0.05 deg/s).  Zero with fewer than ``min_samples``.
    """
    pair = usable[:-1] & usable[1:]
    if pair.sum() < min_samples:
        return np.zeros(3)
    r = matrix_from_quaternion(quats)
    rates = rotvec_from_matrix(np.swapaxes(r[:-1], -1, -2) @ r[1:]) / np.diff(t)[:, None]
    return (gyro[1:] - rates)[pair].mean(axis=0)


@dataclass(eq=False)
class _PassState:
    """The AHRS (:mod:`.methods`) at the end of a pass and what its next update needs, to continue the
    pass sample by sample (:mod:`.streaming`) exactly as :func:`_run_filter` would have gone on."""

    ahrs: object
    last_time: float  # s, the last valid sample's


def _filter_rows(ahrs, rows, with_mag, restart, dt, gyro, accel, mag_c):
    """The AHRS's updates on the samples ``rows`` (indices into ``gyro``, ``accel``, ``mag_c``, SI units):
    ``(len(rows), 4)`` quaternions wxyz (NWU), start-up, magnetometer-disturbed and heading-doubtful
    flags (:attr:`.methods.AhrsBatch.heading_doubtful`).  ``with_mag``,
    ``restart`` (before the sample), ``dt`` (s): per row.  One batch: the method's own loop, the same
    updates as sample by sample (:meth:`.methods.VqfAhrs.update_batch`)."""
    with_mag = np.asarray(with_mag, bool)
    mag = np.where(with_mag[:, None], mag_c[rows], np.nan) if with_mag.any() else None
    out = ahrs.update_batch(gyro[rows], accel[rows], mag, dt, restart)
    return out.quaternions, out.starting, out.magnetometer_disturbed, out.heading_doubtful


def _run_filter(config: AhrsConfig, rate: float, period: float, t, valid, use_mag, gyro, accel, mag_c, initial_bias=None):
    """One pass of the AHRS over the samples: quaternions ``(n, 4)`` wxyz, start-up,
    magnetometer-disturbed and heading-doubtful flags ``(n,)``, the restarts ``[(after_s, gap_s)]``, the gyro bias (rad/s)
    and the filter's :class:`_PassState` at the end.

    Everything that can be is decided before the filter runs (gaps, sample periods), then it runs
    over the valid samples in one batch (:func:`_filter_rows`).
    """
    n = len(t)
    ahrs = _method(config, rate)
    if initial_bias is not None:
        ahrs.seed_gyro_bias(initial_bias)
    idx = np.flatnonzero(valid)
    dt = np.diff(t[idx], prepend=t[idx[0]] - period)
    restart = dt > config.max_gap_s
    dt = np.where(restart, period, dt)
    restarts = [(float(t[idx[i - 1]]), float(t[idx[i]] - t[idx[i - 1]])) for i in np.flatnonzero(restart)]
    quats, startup, ignored, doubtful = _filter_rows(ahrs, idx, use_mag[idx], restart, dt, gyro, accel, mag_c)
    # Invalid samples hold the last valid orientation (identity before the first one).
    held = np.maximum.accumulate(np.where(valid, np.cumsum(valid) - 1, -1))
    full_q = np.where(held[:, None] >= 0, quats[np.maximum(held, 0)], [1.0, 0.0, 0.0, 0.0])
    full_startup = np.ones(n, bool)
    full_startup[idx] = startup
    full_ignored = np.zeros(n, bool)
    full_ignored[idx] = ignored
    full_doubtful = np.zeros(n, bool)
    full_doubtful[idx] = doubtful
    state = _PassState(ahrs, float(t[idx[-1]]))
    return full_q, full_startup, full_ignored, full_doubtful, restarts, ahrs.gyro_bias, state


def _issue_messages(
    name: str,
    config: AhrsConfig,
    n_invalid: int,
    invalid_at: str,
    n_mag_missing: int,
    mag_missing_at: str,
    hard: HardIronFit,
    restarts,
    rejected_at: str,
) -> list[str]:
    """The problems :attr:`OrientationTrack.issues` names, from counts and :func:`describe_runs` texts
    (``rejected_at`` empty when the magnetometer was never rejected for long)."""
    issues = []
    if n_invalid:
        issues.append(
            f"{name} IMU: {n_invalid} invalid samples (NaN or inf gyro/accelerometer) at {invalid_at}; confidence 0 there"
        )
    if config.use_magnetometer and n_mag_missing:
        issues.append(
            f"{name} IMU: magnetometer missing on {n_mag_missing} samples ({mag_missing_at}); heading from the gyro there"
        )
    if config.use_magnetometer and config.fit_hard_iron and not hard.observable:
        issues.append(
            f"{name} IMU: too little rotation to estimate the magnetometer's hard iron; "
            "heading may be off by a constant (calibration absorbs it)"
        )
    elif config.use_magnetometer and config.fit_hard_iron and not hard.accepted:
        issues.append(
            f"{name} IMU: hard-iron fit of {np.linalg.norm(hard.offset):.1f} uT not applied ({hard.reason}); "
            "the magnetometer is used as it reads"
        )
    for at, gap in restarts:
        issues.append(
            f"{name} IMU: gap of {gap:.2f} s after {at:.2f} s; filter restarted (confidence 0 for "
            f"{config.restart_settle_s:g} s, then half until its start-up ends)"
        )
    if rejected_at:
        issues.append(f"{name} IMU: magnetometer rejected (disturbed field) at {rejected_at}; heading from the gyro there")
    return issues


def _min_rejection_run(rate: float) -> int:
    """Samples the magnetometer must stay rejected before it is an issue (0.2 s)."""
    return max(1, round(0.2 * rate))


def _issues(name: str, config: AhrsConfig, t, valid, mag_ok, hard: HardIronFit, restarts, ignored, rate: float) -> list[str]:
    """:func:`_issue_messages` from the per-sample flags ``(n,)`` at ``t`` (NaN where not finite)."""
    long_rejections = _drop_short_runs(ignored, _min_rejection_run(rate))
    missing = valid & ~mag_ok
    return _issue_messages(
        name,
        config,
        int((~valid).sum()),
        describe_runs(t, ~valid),
        int(missing.sum()),
        describe_runs(t, missing),
        hard,
        restarts,
        describe_runs(t, long_rejections) if long_rejections.any() else "",
    )


def _confidence(valid, startup, mag_ok, doubtful, config: AhrsConfig, settled=False) -> np.ndarray:
    """``(n,)`` :attr:`OrientationTrack.confidence` from the per-sample flags (``doubtful``: the heading
    rests on the gyro or disagrees with the magnetometer, :attr:`.methods.AhrsBatch.heading_doubtful`;
    ``settled``: :func:`_settled_after_restart`): the rule of :func:`.methods.confidence_of`, with the
    project's half confidence while a restart settles."""
    full = np.where((mag_ok & ~doubtful) | (not config.use_magnetometer), 1.0, 0.5)
    return np.where(valid & ~startup, full, np.where(valid & settled, 0.5 * full, 0.0))


def _settled_after_restart(t, startup, restarts, config: AhrsConfig) -> np.ndarray:
    """``(n,)`` bool: samples at ``t (n,)`` s in the start-up of a restart (not the first start)
    at least ``restart_settle_s`` after it; ``restarts`` ``[(after_s, gap_s)]`` in time order."""
    if not restarts or not np.any(startup):
        return np.zeros(len(t), bool)
    at = np.array([after + gap for after, gap in restarts])
    k = np.searchsorted(at, t, side="right") - 1
    return startup & (k >= 0) & (t - at[np.maximum(k, 0)] >= config.restart_settle_s)


@dataclass(eq=False)
class _Offline:
    """What :func:`track_orientations` computes, with what :mod:`.streaming` continues from: the last
    pass's quaternions ``(n, 4)``, the rate it ran at, the gyro bias it started from (rad/s; None for
    the first pass) and its :class:`_PassState`."""

    track: OrientationTrack
    quats: np.ndarray
    valid: np.ndarray
    mag_ok: np.ndarray
    rate: float
    period: float
    restarts: list
    seed: np.ndarray | None
    state: _PassState


def _track(gyro, accel, mag, t, finite_t, valid, mag_ok, config: AhrsConfig, name: str) -> _Offline:
    """:func:`track_orientations` on checked arrays with at least one valid sample."""
    n = len(t)
    tv = t[valid]
    period = float(np.clip(np.median(np.diff(tv)), *PERIOD_RANGE_S)) if len(tv) > 1 else 0.01
    rate = 1.0 / period
    hard = HardIronFit(np.zeros(3), math.nan, 0, False)
    if config.use_magnetometer and config.fit_hard_iron:
        hard = fit_hard_iron(gyro, mag, t, config.hard_iron_lag_s, valid=mag_ok)
    gyro_v, accel_v = (np.ascontiguousarray(np.where(valid[:, None], a, 0.0)) for a in (gyro, accel))
    mag_c = np.ascontiguousarray(np.where(mag_ok[:, None], mag - hard.correction, 0.0))

    inputs = (t, valid, mag_ok if config.use_magnetometer else np.zeros(n, bool), gyro_v, accel_v, mag_c)
    quats, startup, ignored, doubtful, restarts, bias, state = _run_filter(config, rate, period, *inputs)
    seed_used = None
    if config.gyro_offset and config.refine_gyro_offset:
        # VQF's own estimate at the end of a pass is what it learnt while the arm moved, slowly; the
        # gyro's excess over its rates is the better seed (simulated arms that never rest: 5.2 / 1.1 deg
        # absolute / varying error with its own, 3.7 / 0.9 with this; BROAD, whose trials start at
        # rest, the same to 0.01 deg).  imufusion's offset, learnt while still, is kept when it has one.
        own = bias if config.method == "imufusion" else np.zeros(3)
        seed = own if np.linalg.norm(own) > 0 else _offset_from_rates(quats, t, gyro_v, valid & ~startup & ~ignored)
        if np.linalg.norm(seed) > math.radians(0.05):  # rerun from the start with it
            quats, startup, ignored, doubtful, restarts, bias, state = _run_filter(
                config, rate, period, *inputs, initial_bias=seed
            )
            seed_used = seed
    issues = _issues(name, config, np.where(finite_t, t, np.nan), valid, mag_ok, hard, restarts, ignored, rate)

    confidence = _confidence(valid, startup, mag_ok, doubtful, config, _settled_after_restart(t, startup, restarts, config))
    rotations = matrix_from_quaternion(quats)
    track = OrientationTrack(name, t, rotations, confidence, ignored, bias, hard, config.max_gap_s, tuple(issues))
    return _Offline(track, quats, valid, mag_ok, rate, period, restarts, seed_used, state)


def track_orientations(samples, timestamps, config: AhrsConfig = AhrsConfig(), name: str = "imu") -> OrientationTrack:
    """Run one IMU's AHRS over a session.

    Args:
        samples: ``gyro`` (rad/s), ``accel`` (m/s^2) and ``mag`` (uT), each ``(n, 3)`` in the
            sensor frame, as attributes (``ImuSamples``) or keys (a recording's ``Stream``).
        timestamps: ``(n,)`` s, strictly increasing where finite.
        config: :class:`AhrsConfig`.
        name: the IMU's name for :attr:`OrientationTrack.issues`.

    Returns:
        :class:`OrientationTrack` with sensor-to-earth (NWU) rotations.
    """
    gyro, accel, mag = _as_arrays(samples)
    t = np.asarray(timestamps, float)
    n = len(gyro)
    if t.shape != (n,):
        raise ValueError(f"{name} IMU: timestamps must be ({n},) like the samples, got shape {t.shape}")
    if n == 0:
        return OrientationTrack.missing(name, "no samples")
    finite_t = np.isfinite(t)
    if np.any(np.diff(t[finite_t]) <= 0):
        raise ValueError(f"{name} IMU: timestamps must increase strictly")
    valid = finite_t & np.isfinite(gyro).all(1) & np.isfinite(accel).all(1)
    mag_ok = np.isfinite(mag).all(1) & valid
    if not valid.any():
        return OrientationTrack.missing(name, f"all {n} samples are invalid (NaN or inf)")
    return _track(gyro, accel, mag, t, finite_t, valid, mag_ok, config, name).track


def estimate_orientations(samples, timestamps, config: AhrsConfig = AhrsConfig()) -> np.ndarray:
    """``(n, 3, 3)`` sensor-to-earth (NWU) rotations of one IMU (:func:`track_orientations` without the extras).

    Convert to the camera frame with :func:`.frames.earth_to_camera` (nominal) or a calibration.
    """
    return track_orientations(samples, timestamps, config).rotations


def track_recording(recording, config: AhrsConfig = AhrsConfig(), segments=("hand", "forearm", "upper_arm")) -> dict:
    """``{segment: OrientationTrack}`` for the streams ``imu/<segment>`` of a loaded recording.

    A missing or empty stream gives :meth:`OrientationTrack.missing` (named in its issues).
    """
    tracks = {}
    for segment in segments:
        stream = recording.streams.get(f"imu/{segment}")
        if stream is None or len(stream) == 0:
            tracks[segment] = OrientationTrack.missing(
                segment, "no stream in the recording" if stream is None else "empty stream"
            )
            continue
        tracks[segment] = track_orientations(stream, stream.timestamps, config, name=segment)
    return tracks


__all__ = [
    "AhrsConfig",
    "EARTH_FIELD_RANGE_UT",
    "HardIronFit",
    "OrientationTrack",
    "estimate_orientations",
    "fit_hard_iron",
    "track_orientations",
    "track_recording",
]
