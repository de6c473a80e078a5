"""Per-wear normalisation of the glove's sensors, from the readings alone (no labels).

Every time the glove is put on, each stretch sensor sits differently on the hand: its reading
changes by a gain and an offset (the sensor's rest stretch and how far a joint's motion stretches
it).  Over a window of natural motion, each sensor's **midrange** (the mean of its 2nd and 98th
percentiles) and **range** (their difference) follow that gain and offset; the normalised
reading is ``u = (x - midrange) / range``.  Base models trained on readings normalised the same
way (each training wear by its own readings) then serve any wear whose normalisation is known.

Percentiles of the range, not the mean and standard deviation: the mean moves with the poses that
happen to fill the window, the extremes of natural motion much less.  On the smart-textile
recordings, with the training wears normalised over whole recordings and the new wear over its
first 20 s, the ridge model's RMSE is 0.019 with the range and 0.028 with mean and sd.

Bad input: a sensor that is missing (not finite) or repeats one value (stuck, saturated at the
converter's full scale, or disconnected at 0) in more than :attr:`NormalisationSettings.fault_share`
of the window is named in :attr:`WearNormalisation.faults`, gets no normalisation of its own and
is left out by the model (:meth:`~.model.GloveModel.for_wear`).  A window with too little motion
(the median sensor's range under :attr:`NormalisationSettings.min_motion` of the range the model
expects) keeps the previous wear's normalisation and says so.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ...values import frozen_array

#: The percentiles whose midrange and difference normalise a sensor.
PERCENTILES = (2.0, 98.0)
#: The most a wear's range may differ from the population's (either way), in the labelled fit.
MAX_GAIN = 4.0


@dataclass(frozen=True)
class NormalisationSettings:
    """How a wear's normalisation is measured.

    Attributes:
        min_frames: fewer usable frames than this in the window is too little to normalise on.
        fault_share: a sensor missing or repeating one value in more than this share of the window
            is faulty (stuck, saturated or disconnected).
        min_motion: the window has too little motion when the median sensor's range is below this
            share of the range the model expects (its training wears' median range, pF).
        stuck_share: with enough motion, a sensor whose range is under this share of the expected
            is stuck (a noisy stuck reading repeats no value).
        min_gain_evidence: a labelled window (:meth:`WearNormalisation.from_labels`) has too little
            motion when its poses tell the wear's common gain less precisely than this many times
            the training wears' spread of gains does (a hand held still tells the offsets only).
        min_sensor_coverage: with a previous normalisation, a sensor whose range is under this
            share of the expected one did not move through its range (its joints hardly moved): its
            range stays the previous one, and its midrange moves from the previous one only as far
            as the window's readings need to lie within that range.
    """

    min_frames: int = 30
    fault_share: float = 0.2
    min_motion: float = 0.3
    stuck_share: float = 0.05
    min_gain_evidence: float = 1.0
    min_sensor_coverage: float = 0.4

    def __post_init__(self):
        if int(self.min_frames) < 2:
            raise ValueError(f"min_frames must be at least 2, got {self.min_frames}")
        if not 0.0 < self.fault_share < 1.0:
            raise ValueError(f"fault_share must lie in (0, 1), got {self.fault_share}")
        if not (self.min_motion >= 0.0 and self.min_sensor_coverage >= 0.0):
            raise ValueError(
                f"min_motion and min_sensor_coverage must be non-negative, got {self.min_motion}, {self.min_sensor_coverage}"
            )


@dataclass(frozen=True, eq=False)
class WearNormalisation:
    """One wear's normalisation ``u = (x - midrange_pf) / range_pf`` per sensor.

    Attributes:
        midrange_pf, range_pf: ``(S,)`` pF; NaN for a faulty sensor.
        faults: ``{sensor index: "missing" | "stuck" | "saturated" | "disconnected"}``.
        frames: frames in the window.
        note: why the window was not used (too little motion or too few frames), or "".
        measured_share: the share of the usable sensors whose range the window measured (the
            others hardly moved: ``NormalisationSettings.min_sensor_coverage``).
    """

    midrange_pf: np.ndarray
    range_pf: np.ndarray
    faults: Mapping[int, str] = field(default_factory=dict)
    frames: int = 0
    note: str = ""
    measured_share: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "midrange_pf", frozen_array(self.midrange_pf))
        object.__setattr__(self, "range_pf", frozen_array(self.range_pf))
        if self.midrange_pf.shape != self.range_pf.shape or self.midrange_pf.ndim != 1:
            raise ValueError(
                f"midrange_pf and range_pf must both be (S,), got {self.midrange_pf.shape} and {self.range_pf.shape}"
            )

    @property
    def n_sensors(self) -> int:
        return len(self.range_pf)

    @property
    def usable(self) -> np.ndarray:
        """``(S,)`` bool: the sensors with a normalisation of their own."""
        return np.isfinite(self.range_pf) & (np.nan_to_num(self.range_pf) > 0)

    @property
    def kept_previous(self) -> bool:
        """Whether the window was refused and an earlier normalisation kept (see :attr:`note`)."""
        return bool(self.note)

    def apply(self, readings) -> np.ndarray:
        """``(..., S)`` normalised readings (NaN for faulty sensors) from ``readings (..., S)`` pF."""
        x = np.asarray(readings, float)
        with np.errstate(invalid="ignore"):
            return (x - self.midrange_pf) / self.range_pf

    def describe(self, names=None) -> str:
        """One line for people: faulty sensors and any refusal."""
        names = names or [f"sensor {i + 1}" for i in range(self.n_sensors)]
        parts = [f"{self.frames} frames"]
        if self.faults:
            parts.append("left out: " + ", ".join(f"{names[i]} {kind}" for i, kind in sorted(self.faults.items())))
        if self.note:
            parts.append(self.note)
        return "glove normalisation: " + "; ".join(parts)

    @classmethod
    def identity(cls, n_sensors: int) -> WearNormalisation:
        """No normalisation (midrange 0, range 1): what a model trained on raw readings expects."""
        return cls(np.zeros(n_sensors), np.ones(n_sensors))

    @classmethod
    def from_readings(
        cls,
        readings,
        settings: NormalisationSettings = NormalisationSettings(),
        expected_range_pf=None,
        previous: WearNormalisation | None = None,
    ) -> WearNormalisation:
        """The normalisation of the wear that produced ``readings (n, S)`` pF (a window of natural motion).

        ``expected_range_pf (S,)``: the range the model expects of each sensor, for the motion check
        (none without).  ``previous``: kept (with a note) when the window is refused; without one a
        refused window still gives its own figures, with the note.
        """
        x = np.asarray(readings, float)
        if x.ndim != 2 or x.shape[1] < 1:
            raise ValueError(f"glove readings must be (n, S) pF, got shape {x.shape}")
        n, s = x.shape
        finite = np.isfinite(x)
        faults: dict[int, str] = {}
        missing = 1.0 - finite.mean(axis=0) if n else np.ones(s)
        # The most repeated value per sensor (a stuck, clipped or disconnected reading repeats; a live
        # one, read through noise, almost never does).
        ordered = np.sort(np.where(finite, x, np.nan), axis=0)
        repeat_share, repeated = _most_repeated(ordered)
        lo, hi = np.full(s, np.nan), np.full(s, np.nan)
        seen = finite.any(axis=0)  # a sensor with no finite reading has no percentiles (and no warning)
        if seen.any():
            lo[seen], hi[seen] = np.nanpercentile(np.where(finite, x, np.nan)[:, seen], PERCENTILES, axis=0)
        for i in np.flatnonzero(missing > settings.fault_share):
            faults[int(i)] = "missing"
        for i in np.flatnonzero(repeat_share > settings.fault_share):
            if int(i) in faults:
                continue
            value = repeated[i]
            # Clipped at the top of a range it otherwise moves through: saturated; no range at all: stuck.
            kind = "disconnected" if value <= 0 else "saturated" if lo[i] < value >= hi[i] else "stuck"
            faults[int(i)] = kind
        bad = np.zeros(s, bool)
        bad[list(faults)] = True
        spread = np.where(bad, np.nan, hi - lo)
        bad |= ~(spread > 0)
        for i in np.flatnonzero(bad):
            faults.setdefault(int(i), "stuck")
        midrange = np.where(bad, np.nan, 0.5 * (lo + hi))
        spread = np.where(bad, np.nan, spread)
        note, measured_share = "", 1.0
        usable_frames = int(finite[:, ~bad].all(axis=1).sum()) if (~bad).any() else 0
        if usable_frames < settings.min_frames:
            note = f"too few frames to normalise on ({usable_frames} < {settings.min_frames})"
        elif expected_range_pf is not None:
            expected = np.asarray(expected_range_pf, float)
            # A sensor that barely moves while the others do is stuck (read through noise, it repeats no value).
            dead = ~bad & (spread < settings.stuck_share * expected) & (np.nanmedian(spread / expected) >= settings.min_motion)
            for i in np.flatnonzero(dead):
                faults[int(i)] = "stuck"
            midrange, spread = np.where(dead, np.nan, midrange), np.where(dead, np.nan, spread)
            bad |= dead
            motion = float(np.nanmedian(spread / expected)) if (~bad).any() else 0.0
            if not motion >= settings.min_motion:
                note = f"too little motion to normalise on (median sensor range {motion:.0%} of the expected)"
            elif previous is not None:
                # A sensor's gain varies between wears by a fifth or so; a range far below the expected
                # is a joint that did not move, and its percentiles would blow its readings up.
                little = ~bad & (spread < settings.min_sensor_coverage * expected) & np.isfinite(previous.range_pf)
                if little.any():
                    span = previous.range_pf
                    centre = np.clip(previous.midrange_pf, hi - 0.5 * span, lo + 0.5 * span)
                    midrange, spread = np.where(little, centre, midrange), np.where(little, span, spread)
                    measured_share = 1.0 - little.sum() / max((~bad).sum(), 1)
        if note and previous is not None:
            return cls(
                previous.midrange_pf, previous.range_pf, previous.faults, n, note + "; the earlier normalisation kept", 0.0
            )
        return cls(midrange, spread, faults, n, note, 0.0 if note else measured_share)

    @classmethod
    def from_labels(
        cls,
        readings,
        angles,
        response: SensorResponse,
        prior: WearNormalisation,
        settings: NormalisationSettings = NormalisationSettings(),
    ) -> WearNormalisation:
        """The normalisation of the wear that produced ``readings (n, S)`` pF while the hand took the
        labelled ``angles (n, D)``: each sensor's offset and range fitted to the training wears'
        :class:`SensorResponse` (``x = midrange + range * h(angles)``), an empirical-Bayes update of
        ``prior`` (the training wears' median normalisation).

        Unlike percentiles, this needs no full range of motion: a window of a few poses gives the
        offsets, and the ranges move from the population's towards the wear's as the window's motion
        (the spread of ``h`` over it) grows.  The ranges share one gain of the wear over the
        population (the sensors of one glove on one hand stretch alike), measured from every sensor
        that moved; each sensor's own range is shrunk towards that gain by the training wears' spread
        about it.  Faults are found as by :meth:`from_readings` and left out; frames with a label or
        a usable reading missing are not used.
        """
        x, y = np.asarray(readings, float), np.asarray(angles, float)
        if x.ndim != 2 or y.ndim != 2 or len(x) != len(y):
            raise ValueError(f"readings (n, S) and angles (n, D) must have the same frames, got {x.shape} and {y.shape}")
        if x.shape[1] != response.n_sensors or y.shape[1] != response.n_outputs:
            raise ValueError(
                f"the sensor response is for {response.n_sensors} sensors and {response.n_outputs} outputs, "
                f"got readings {x.shape} and angles {y.shape}"
            )
        label_free = cls.from_readings(x, settings, expected_range_pf=prior.range_pf)
        use = label_free.usable & prior.usable  # (a sensor the prior has no range for is left out)
        rows = np.all(np.isfinite(y), axis=1) & np.all(np.isfinite(x[:, use]), axis=1)
        n = int(rows.sum())
        if n < settings.min_frames or not use.any():
            return cls(
                prior.midrange_pf,
                prior.range_pf,
                label_free.faults,
                len(x),
                f"too few labelled frames to normalise on ({n} < {settings.min_frames}); the earlier normalisation kept",
            )
        xs, h = x[rows][:, use], response.predict(y[rows])[:, use]
        p = prior.range_pf[use]
        h_mean, x_mean = h.mean(axis=0), xs.mean(axis=0)
        hc, xc = h - h_mean, xs - x_mean
        shh = np.sum(hc * hc, axis=0)
        slope = np.sum(hc * xc, axis=0) / np.maximum(shh, 1e-12)
        # The residual (pF^2 per frame): the window's, and never below the response's own misfit in training.
        noise = np.maximum(np.mean((xc - slope * hc) ** 2, axis=0), (response.residual_sd[use] * p) ** 2)
        precision = shh / noise  # of the slope, 1 / pF^2
        # The wear's gain over the population: the sensors' log slopes, each weighted by its precision
        # (and the sensor's own spread about the common gain), under the training wears' spread of gains.
        # (The log slope's variance is taken at the population's range, not at the slope: a sensor that
        # barely moved has a slope of noise, which must not claim the precision of a large one.)
        moved = slope > 0
        log_ratio = np.clip(np.log(np.where(moved, slope, 1.0) / p), -np.log(MAX_GAIN), np.log(MAX_GAIN))
        var = 1.0 / np.maximum(precision * p**2, 1e-300) + response.sensor_gain_sd[use] ** 2
        info = np.where(moved, 1.0 / var, 0.0)
        evidence = float(np.sum(info)) * response.gain_sd**2  # the window's precision on the gain over the prior's
        if not evidence >= settings.min_gain_evidence:
            return cls(
                prior.midrange_pf,
                prior.range_pf,
                label_free.faults,
                len(x),
                f"too little motion to normalise on (the labelled poses tell the glove's gain {evidence:.2g} "
                f"times as well as the population does); the earlier normalisation kept",
            )
        log_gain = np.sum(info * log_ratio) / (np.sum(info) + 1.0 / response.gain_sd**2)
        centre = np.exp(log_gain) * p
        prior_precision = 1.0 / (response.sensor_gain_sd[use] * centre) ** 2
        spread = (precision * slope + prior_precision * centre) / (precision + prior_precision)
        spread = np.maximum(spread, 0.05 * centre)  # a negative or vanishing slope: noise, not this sensor's range
        midrange = np.full(len(use), np.nan)
        ranges = np.full(len(use), np.nan)
        midrange[use], ranges[use] = x_mean - spread * h_mean, spread
        return cls(midrange, ranges, label_free.faults, len(x))


def _most_repeated(ordered) -> tuple[np.ndarray, np.ndarray]:
    """Per column of sorted ``ordered (n, S)`` (NaN last): the share of the most repeated finite
    value and that value."""
    n, s = ordered.shape
    if n == 0:
        return np.zeros(s), np.full(s, np.nan)
    # Run lengths of equal values down each sorted column, vectorised over sensors.
    same = np.vstack([np.zeros((1, s), bool), ordered[1:] == ordered[:-1]])
    starts = np.where(~same, np.arange(n)[:, None], 0)
    run_start = np.maximum.accumulate(starts, axis=0)
    run_len = np.arange(n)[:, None] - run_start + 1
    run_len = np.where(np.isfinite(ordered), run_len, 0)
    best = np.argmax(run_len, axis=0)
    cols = np.arange(s)
    return run_len[best, cols] / n, ordered[best, cols]


@dataclass(frozen=True, eq=False)
class SensorResponse:
    """How each sensor's normalised reading follows the angles, learnt on the training wears:
    ``u = h(angles) = [a, a^2, 1] @ weight`` with ``a = (angles - angle_mean) / angle_scale``
    (:meth:`WearNormalisation.from_labels` inverts it for one wear's offsets and ranges).

    Attributes:
        weight: ``(2 D + 1, S)``.
        angle_mean, angle_scale: ``(D,)`` in the angles' unit.
        residual_sd: ``(S,)`` the response's misfit in training, normalised units (a share of the range).
        sensor_gain_sd: ``(S,)`` the spread (sd of the log) of a sensor's range about its wear's
            common gain over the training wears.
        gain_sd: the spread (sd of the log) of the wears' common gain over the population's ranges.
    """

    weight: np.ndarray
    angle_mean: np.ndarray
    angle_scale: np.ndarray
    residual_sd: np.ndarray
    sensor_gain_sd: np.ndarray
    gain_sd: float

    #: The least spread assumed of gains between wears (sd of the log): a few training wears, all of
    #: one or two people, understate how far a new wearer's hand may differ.
    MIN_GAIN_SD: ClassVar[float] = 0.3
    #: The least spread assumed of one sensor's range about its wear's common gain (sd of the log).
    MIN_SENSOR_GAIN_SD: ClassVar[float] = 0.03

    def __post_init__(self):
        for name in ("weight", "angle_mean", "angle_scale", "residual_sd", "sensor_gain_sd"):
            object.__setattr__(self, name, frozen_array(getattr(self, name)))
        d, s = len(self.angle_mean), self.weight.shape[-1]
        if (
            self.weight.shape != (2 * d + 1, s)
            or self.angle_scale.shape != (d,)
            or self.residual_sd.shape != (s,)
            or self.sensor_gain_sd.shape != (s,)
        ):
            raise ValueError(
                f"SensorResponse shapes disagree: weight {self.weight.shape}, angles {self.angle_mean.shape} "
                f"{self.angle_scale.shape}, residual_sd {self.residual_sd.shape}, sensor_gain_sd "
                f"{self.sensor_gain_sd.shape}"
            )
        if not (np.all(self.angle_scale > 0) and self.gain_sd > 0 and np.all(self.sensor_gain_sd > 0)):
            raise ValueError("SensorResponse needs positive angle scales and gain spreads")

    @property
    def n_sensors(self) -> int:
        return self.weight.shape[1]

    @property
    def n_outputs(self) -> int:
        return len(self.angle_mean)

    def predict(self, angles) -> np.ndarray:
        """``(n, S)`` normalised readings expected at ``angles (n, D)``."""
        a = (np.asarray(angles, float) - self.angle_mean) / self.angle_scale
        return np.concatenate([a, a * a], axis=-1) @ self.weight[:-1] + self.weight[-1]

    def to_arrays(self) -> dict:
        """``{"weight": (2D+1, S), "angles": (D, 2), "spread": (S + 1, 2)}``: the response as the model
        file stores it (``spread``: residual_sd and sensor_gain_sd per sensor, then gain_sd)."""
        spread = np.vstack([np.stack([self.residual_sd, self.sensor_gain_sd], axis=1), [self.gain_sd, self.gain_sd]])
        return {"weight": self.weight, "angles": np.stack([self.angle_mean, self.angle_scale], axis=1), "spread": spread}

    @classmethod
    def from_arrays(cls, weight, angles, spread) -> SensorResponse:
        spread = np.asarray(spread, float)
        return cls(
            weight, np.asarray(angles)[:, 0], np.asarray(angles)[:, 1], spread[:-1, 0], spread[:-1, 1], float(spread[-1, 0])
        )

    @classmethod
    def fit(cls, u, angles, norms: list[WearNormalisation], lam: float = 1e-3) -> SensorResponse:
        """The response of normalised readings ``u (n, S)`` to ``angles (n, D)`` (ridge, ``lam`` per
        frame on standardised features), and the spread of the training wears' ranges ``norms``."""
        u, y = np.asarray(u, float), np.asarray(angles, float)
        if u.ndim != 2 or y.ndim != 2 or len(u) != len(y) or len(u) < 10:
            raise ValueError(f"a sensor response needs u (n, S) and angles (n, D) with n >= 10, got {u.shape} and {y.shape}")
        mean, scale = y.mean(axis=0), np.maximum(y.std(axis=0), 1e-9)
        a = (y - mean) / scale
        feats = np.concatenate([a, a * a, np.ones((len(a), 1))], axis=1)
        gram = feats.T @ feats
        gram[np.diag_indices(gram.shape[0] - 1)] += lam * len(feats)  # the intercept unpenalised
        weight = np.linalg.solve(gram, feats.T @ u)
        residual_sd = np.sqrt(np.mean((u - feats @ weight) ** 2, axis=0))
        ranges = np.array([n.range_pf for n in norms], float)  # (W, S)
        with np.errstate(invalid="ignore", divide="ignore"):
            log_r = np.log(ranges / np.nanmedian(ranges, axis=0))
        common = np.nanmedian(log_r, axis=1, keepdims=True)  # each wear's common gain
        about = log_r - common
        sensor_sd = np.sqrt(np.nanmean(about**2, axis=0)) if len(norms) > 1 else np.zeros(u.shape[1])
        gain_sd = float(np.sqrt(np.mean(common**2))) if len(norms) > 1 else 0.0
        return cls(
            weight,
            mean,
            scale,
            residual_sd,
            np.maximum(np.nan_to_num(sensor_sd), cls.MIN_SENSOR_GAIN_SD),
            max(gain_sd, cls.MIN_GAIN_SD),
        )


def normalise_wears(readings, wears, settings: NormalisationSettings = NormalisationSettings()):
    """Training readings ``(n, S)`` pF of wears ``(n,)`` (0 .. W-1), each normalised by its own readings.

    Returns ``u (n, S)`` (NaN where a sensor was faulty in its wear) and the list of the wears'
    :class:`WearNormalisation`.
    """
    x = np.asarray(readings, float)
    wears = np.asarray(wears)
    if wears.shape != (len(x),):
        raise ValueError(f"wears must be ({len(x)},), got {wears.shape}")
    norms = [WearNormalisation.from_readings(x[wears == w], settings) for w in range(int(wears.max()) + 1)]
    u = np.empty_like(x)
    for w, norm in enumerate(norms):  # wears, each vectorised over its frames
        u[wears == w] = norm.apply(x[wears == w])
    return u, norms


__all__ = [
    "NormalisationSettings",
    "PERCENTILES",
    "SensorResponse",
    "WearNormalisation",
    "normalise_wears",
]
