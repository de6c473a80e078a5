"""Wearing the glove: what changes each time it is put on.

:class:`GloveWear` holds one wearing's per-sensor gain, offset, pre-strain, placement shift and
warm-up after donning; :class:`WearSpread` is how far wearings differ, and
:meth:`GloveWear.sample` draws one.  Fixed for a whole wearing, unlike the electronics' noise
and drift over time (``electronics``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ...values import frozen_array
from .layout import N_SENSORS


@dataclass(frozen=True)
class WearSpread:
    """Spread of the per-wear values :meth:`GloveWear.sample` draws.

    Gains are log-normal (``gain_sd`` per sensor times ``common_gain_sd`` for the whole glove),
    offsets are a fraction of ``C0``, shifts in mm along the digit, warm-up a fraction of ``C0``.
    """

    gain_sd: float = 0.12
    common_gain_sd: float = 0.05
    offset_sd: float = 0.03
    prestrain_sd: float = 0.01
    shift_sd_mm: float = 2.0
    warmup_mean: float = 0.01
    warmup_sd: float = 0.005
    warmup_sensor_sd: float = 0.003
    warmup_tau_s: float = 180.0

    @classmethod
    def smart_textile(cls) -> WearSpread:
        """Wears as different as the smart-textile glove's subjects (``docs/simulator.md``), with
        :meth:`~handfusion.sim.glove.GloveSimulator.smart_textile`: one gain for every sensor, of
        log sd 0.17, which with the simulated hands' sizes makes the 0.25 measured there over
        subjects; the rest level moved only with that gain (offsets 0.0003 of ``C0``, no pre-strain
        of the wear's own); no placement shift."""
        return cls(gain_sd=0.0, common_gain_sd=0.17, offset_sd=0.0003, prestrain_sd=0.0, shift_sd_mm=0.0)


@dataclass(frozen=True, eq=False)
class GloveWear:
    """One wearing of the glove: what changes each time it is put on (``(S,)`` arrays).

    Attributes:
        gain: strain coupling factor per sensor (1 nominal).
        offset: capacitance offset, fraction of the sensor's ``C0``.
        prestrain: extra strain at rest.
        shift_mm: how far distal of its nominal place the sensor sits along the digit (mm); it
            moves the sensor's weight between the joints it spans and off a joint it sits on.
        warmup: gain change once warm, fraction; approached as ``1 - exp(-(t - donned_s) / warmup_tau_s)``.
        warmup_tau_s: s.
        donned_s: when the glove was put on, on the readings' clock (s).
    """

    gain: np.ndarray
    offset: np.ndarray
    prestrain: np.ndarray
    shift_mm: np.ndarray
    warmup: np.ndarray
    warmup_tau_s: float = 180.0
    donned_s: float = 0.0

    def __post_init__(self):
        n = np.shape(self.gain)
        for name in ("gain", "offset", "prestrain", "shift_mm", "warmup"):
            v = np.asarray(getattr(self, name), float)
            if v.ndim != 1 or v.shape != n or not np.all(np.isfinite(v)):
                raise ValueError(f"GloveWear.{name} must be a finite (S,) array like gain {n}, got shape {v.shape}")
            object.__setattr__(self, name, frozen_array(v))
        if not np.all(self.gain > 0):
            raise ValueError("GloveWear.gain must be positive")
        if not self.warmup_tau_s > 0:
            raise ValueError(f"GloveWear.warmup_tau_s must be positive, got {self.warmup_tau_s}")

    def __len__(self) -> int:
        return len(self.gain)

    @classmethod
    def nominal(cls, n_sensors: int = N_SENSORS) -> GloveWear:
        """The glove sitting exactly as designed: gains 1, no offsets, shifts or warm-up."""
        z = np.zeros(n_sensors)
        return cls(gain=np.ones(n_sensors), offset=z, prestrain=z, shift_mm=z, warmup=z)

    @classmethod
    def sample(
        cls, rng: np.random.Generator, n_sensors: int = N_SENSORS, spread: WearSpread = WearSpread(), donned_s: float = 0.0
    ) -> GloveWear:
        """Draw a fresh wearing from ``rng``."""
        n = n_sensors
        gain = np.exp(rng.normal(0.0, spread.gain_sd, n) + rng.normal(0.0, spread.common_gain_sd))
        offset = rng.normal(0.0, spread.offset_sd, n)
        prestrain = rng.normal(0.0, spread.prestrain_sd, n)
        shift = rng.normal(0.0, spread.shift_sd_mm, n)
        warmup = rng.normal(spread.warmup_mean, spread.warmup_sd) + rng.normal(0.0, spread.warmup_sensor_sd, n)
        return cls(gain, offset, prestrain, shift, warmup, spread.warmup_tau_s, donned_s)

    def to_dict(self) -> dict:
        """JSON-able values for recording metadata."""
        d = {k: getattr(self, k).tolist() for k in ("gain", "offset", "prestrain", "shift_mm", "warmup")}
        return {**d, "warmup_tau_s": float(self.warmup_tau_s), "donned_s": float(self.donned_s)}

    @classmethod
    def from_dict(cls, d: Mapping) -> GloveWear:
        return cls(**{k: d[k] for k in ("gain", "offset", "prestrain", "shift_mm", "warmup", "warmup_tau_s", "donned_s")})
