"""Following the glove sensors' drift without labels, from the low envelope of their readings.

A stretch sensor's reading has a floor: with its joints extended it is slack (or at its rest
pre-strain) and reads its rest capacitance, whatever else the hand does.  Drift moves that floor
with everything above it, so the floor's movement is the drift.  :class:`DriftTracker` estimates
each sensor's floor as a low quantile of its readings over a trailing window (as capacitive
touch controllers track their baseline) and subtracts the floor's change since a reference: the
readings a glove model sees stay in the frame they were calibrated in while the camera cannot
see the hand.

The reference is the floor once the first window is full; every reading is corrected against it,
so labels gathered later are in the same frame as the readings the calibration is used on.  A
change of the floor is never taken beyond ``max_offset_sd`` times the model's spread of sensor
offsets between training wearings (:attr:`~.model.GloveModel.offset_sd`): a fist held for the
whole window raises the floor by far more than drift could, and such a floor is not believed
(the last correction stays).  For a per-wear normalised model read for a wear, whose offset spread
says how well the normalisation lines the training wears up rather than how far a sensor drifts
within one, the bound is instead ``max_range_share`` of each sensor's range in the wear (the wear's
:class:`~.normalisation.WearNormalisation` given to the tracker).

Chunk-invariant: the same readings give the same output however they are split into pushes (the
floor is updated every ``step_s`` on a grid of frame counts).  Units: pF, s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import GloveModelError
from .model import GloveModel


@dataclass(frozen=True)
class DriftSettings:
    """How :class:`DriftTracker` follows drift.

    Attributes:
        window_s: trailing window of the floor estimate, s (long enough to see the hand open).
        quantile: the low quantile taken as the floor (0.05: robust to the odd low reading).
        step_s: the floor is re-estimated this often, s.
        max_offset_sd: the largest correction, in units of the model's offset spread (per sensor).
        max_range_share: with the wear's normalisation given, the largest correction as a share of
            each sensor's range in the wear instead.
        rate_hz: the glove's frame rate, Hz (sets the window in frames).
    """

    window_s: float = 60.0
    quantile: float = 0.05
    step_s: float = 0.5
    max_offset_sd: float = 1.0
    max_range_share: float = 0.2
    rate_hz: float = 60.0

    def __post_init__(self):
        if not (
            self.window_s > 0 and self.step_s > 0 and self.rate_hz > 0 and self.max_offset_sd >= 0 and self.max_range_share >= 0
        ):
            raise ValueError(f"DriftSettings need positive window, step and rate and a non-negative bound, got {self}")
        if self.step_s > self.window_s:
            raise ValueError(f"DriftSettings.step_s ({self.step_s}) must not exceed window_s ({self.window_s})")
        if not 0.0 <= self.quantile <= 1.0:
            raise ValueError(f"DriftSettings.quantile must lie in [0, 1], got {self.quantile}")

    @property
    def window_frames(self) -> int:
        return max(int(round(self.window_s * self.rate_hz)), 1)

    @property
    def step_frames(self) -> int:
        return max(int(round(self.step_s * self.rate_hz)), 1)


class DriftTracker:
    """Streaming drift compensation for one wearing: ``push(readings (n, S) pF) -> (n, S) pF``.

    Readings the model flags (missing, dead, saturated) do not enter the floor and pass unchanged.
    :attr:`drift_pf` is the correction in use, ``(S,)`` pF (0 until the first window is full).
    ``normalisation``: the wear's :class:`~.normalisation.WearNormalisation` when ``model`` is a
    per-wear normalised model read for that wear (:meth:`~.model.GloveModel.for_wear`); it sets the
    bound on the correction (``DriftSettings.max_range_share``).
    """

    def __init__(self, model: GloveModel, settings: DriftSettings = DriftSettings(), normalisation=None):
        if model.wear_normalised:
            raise GloveModelError(
                "the drift tracker reads raw pF through a model on raw readings; for a per-wear normalised "
                "model give it model.for_wear(normalisation) (the Tracker's wear normaliser follows drift itself)"
            )
        self.model = model
        self.settings = settings
        s = model.n_sensors
        sd = np.asarray(model.offset_sd, float) * np.asarray(model.input_scale, float)
        # Without a known spread (a model trained without wearing ids) the correction is unbounded.
        self._bound = np.where(sd > 0, settings.max_offset_sd * sd, np.inf)
        if normalisation is not None:
            if normalisation.n_sensors != s:
                raise ValueError(f"the normalisation is for {normalisation.n_sensors} sensors, the model for {s}")
            # Normalised per wear, the training wears' offsets hardly differ: their spread is far below
            # the drift of one wear (the floors of the simulated wears move by several times it within
            # minutes), which the sensor's range in the wear bounds instead.
            span = np.where(normalisation.usable, normalisation.range_pf, np.inf)
            self._bound = settings.max_range_share * span
        self._ring = np.full((settings.window_frames, s), np.nan)
        self._frames = 0  # frames pushed so far
        self._reference: np.ndarray | None = None
        self._drift = np.zeros(s)

    @property
    def drift_pf(self) -> np.ndarray:
        return self._drift.copy()

    def push(self, readings) -> np.ndarray:
        """Drift-corrected ``readings (n, S)`` pF (or ``(S,)`` for one frame), in time order."""
        x = np.asarray(readings, float)
        single = x.ndim == 1
        x = np.atleast_2d(x)
        if x.shape[1] != self.model.n_sensors:
            raise ValueError(f"glove readings must be (n, {self.model.n_sensors}) pF, got shape {np.shape(readings)}")
        ok = self.model.check(x).ok
        step, start = self.settings.step_frames, 0
        if single:  # a streamed frame: the loop below for one row, in a few operations
            k = self._frames
            if k % step == 0 and k > 0:
                self._update_floor()
            self._ring[k % len(self._ring)] = np.where(ok[0], x[0], np.nan)
            self._frames = k + 1
            return np.where(ok[0], x[0] - self._drift, x[0])
        usable = np.where(ok, x, np.nan)
        out = np.empty_like(x)
        while start < len(x):  # runs between floor updates: a few per second of readings, not per frame
            k = self._frames
            if k % step == 0 and k > 0:
                self._update_floor()  # from the frames before k
            stop = min(len(x), start + step - k % step)
            rows = np.arange(k, k + stop - start) % len(self._ring)
            self._ring[rows] = usable[start:stop]
            self._frames += stop - start
            out[start:stop] = np.where(ok[start:stop], x[start:stop] - self._drift, x[start:stop])
            start = stop
        return out

    def _update_floor(self) -> None:
        if self._frames < len(self._ring):
            return
        ring, q = self._ring, self.settings.quantile
        if np.isfinite(ring).all():
            floor = np.quantile(ring, q, axis=0)
        else:  # a sensor flagged for most of the window has no floor
            filled = np.isfinite(ring).sum(axis=0) >= len(ring) // 4
            floor = np.full(ring.shape[1], np.nan)
            if filled.any():
                floor[filled] = np.nanquantile(ring[:, filled], q, axis=0)
        if self._reference is None:
            self._reference = floor
            return
        fresh = ~np.isfinite(self._reference) & np.isfinite(floor)  # a sensor that came back later
        self._reference[fresh] = floor[fresh]
        change = floor - self._reference
        # A floor beyond what drift can do is the hand not opening in the window (a held grip):
        # the last correction stays.
        believed = np.isfinite(change) & (np.abs(change) <= self._bound)
        self._drift = np.where(believed, change, self._drift)


__all__ = ["DriftSettings", "DriftTracker"]
