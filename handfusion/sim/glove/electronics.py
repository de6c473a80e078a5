"""The glove's electronics over time: noise, drift, fabric creep, the converter and faulty sensors.

:class:`GloveNoise` (white noise, random-walk drift, creep), :class:`GloveAdc` (clipping to the
converter's range, quantisation) and :class:`SensorFault` (a sensor stuck, dead or saturated for
a while) are the parameters :meth:`GloveSimulator.readings` applies after the static response.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class GloveNoise:
    """What the electronics and the wearing add over time (applied by :meth:`GloveSimulator.readings`).

    Attributes:
        white_pf: white noise, pF RMS per sample.
        drift_per_sqrt_min: random-walk drift, fraction of ``C0`` per sqrt(minute) (std grows as sqrt(t)).
        creep: fraction of the strain that follows the skin with lag ``creep_tau_s`` (fabric creep).
        creep_tau_s: its time constant, s.
    """

    white_pf: float = 0.05
    drift_per_sqrt_min: float = 0.015
    creep: float = 0.05
    creep_tau_s: float = 0.6

    @classmethod
    def none(cls) -> GloveNoise:
        return cls(white_pf=0.0, drift_per_sqrt_min=0.0, creep=0.0)

    @classmethod
    def smart_textile(cls) -> GloveNoise:
        """Noise and drift as measured on the smart-textile glove (``docs/simulator.md``): white noise
        1.6 % of a sensor's range, over its subjects (0.96 pF there; 0.21 pF of the 13 pF of this
        glove's simulated users), drift 0.07 % of ``C0`` per sqrt(minute)."""
        return cls(white_pf=0.21, drift_per_sqrt_min=0.0007)


@dataclass(frozen=True)
class GloveAdc:
    """The capacitance converter: readings are clipped to ``[0, full_scale_pf]`` and quantised to ``bits``."""

    full_scale_pf: float = 250.0
    bits: int = 16
    rate_hz: float = 60.0

    @property
    def lsb_pf(self) -> float:
        """One code step, pF (the top code is exactly ``full_scale_pf``)."""
        return self.full_scale_pf / (2**self.bits - 1)


@dataclass(frozen=True)
class SensorFault:
    """A sensor failing from ``start_s`` to ``end_s`` (s, the readings' clock).

    ``kind``: ``"stuck"`` holds the last reading before ``start_s`` (or ``value_pf`` if given),
    ``"dead"`` reads 0, ``"saturated"`` reads the converter's full scale.
    """

    sensor: str | int
    start_s: float
    kind: str = "stuck"
    value_pf: float | None = None
    end_s: float = math.inf

    def __post_init__(self):
        if self.kind not in ("stuck", "dead", "saturated"):
            raise ValueError(f"fault kind must be 'stuck', 'dead' or 'saturated', got {self.kind!r}")
        if not self.end_s > self.start_s:
            raise ValueError(f"fault must end after it starts: {self.start_s} .. {self.end_s}")
