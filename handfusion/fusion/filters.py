"""Temporal filtering of the fused pose: the One-Euro filter (Casiez et al., CHI 2012).

A first-order low-pass whose cut-off rises with the signal's speed: jitter is removed while the
hand is slow, lag stays small while it moves fast.  Its group delay is at most
``1 / (2 pi min_cutoff_hz)``; the default 10 Hz keeps that under one 60 Hz output frame (16 ms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _alpha(cutoff_hz, dt_s: float):
    """The smoothing factor for a cut-off (Hz, a float or an array) and a step (s)."""
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    return 1.0 / (1.0 + tau / dt_s)


@dataclass(frozen=True)
class OneEuroSettings:
    """``min_cutoff_hz``: cut-off at rest; ``beta``: cut-off gain per unit of speed (per channel unit/s);
    ``derivative_cutoff_hz``: smoothing of the speed estimate."""

    min_cutoff_hz: float = 10.0
    beta: float = 0.05
    derivative_cutoff_hz: float = 1.0

    def __post_init__(self):
        for name in ("min_cutoff_hz", "derivative_cutoff_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"OneEuroSettings.{name} must be positive, got {getattr(self, name)}")
        if not self.beta >= 0:
            raise ValueError(f"OneEuroSettings.beta must be >= 0, got {self.beta}")

    @property
    def max_delay_s(self) -> float:
        """The filter's largest group delay (s), at rest."""
        return 1.0 / (2.0 * math.pi * self.min_cutoff_hz)


class OneEuroFilter:
    """One-Euro filter over ``(C,)`` channels, one sample at a time.

    ``beta`` may be a scalar or ``(C,)`` (channels in different units: mm and rad).  A NaN input
    channel passes through as NaN and restarts that channel at its next finite value.
    """

    def __init__(self, settings: OneEuroSettings = OneEuroSettings(), beta=None):
        self.settings = settings
        self.beta = settings.beta if beta is None else np.asarray(beta, float)
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None
        self._t: float | None = None

    def reset(self) -> None:
        self._x = self._dx = self._t = None

    def __call__(self, t: float, x) -> np.ndarray:
        """The filtered ``(C,)`` value at time ``t`` (s, increasing) of the sample ``x (C,)``."""
        x = np.array(x, float)
        if self._x is None or self._t is None or not t > self._t:
            self._x, self._dx, self._t = x.copy(), np.zeros_like(x), float(t)
            return x
        dt = float(t) - self._t
        fresh = ~np.isfinite(self._x)  # channels restarting after a gap
        restart = bool(fresh.any())
        prev = np.where(fresh, x, self._x) if restart else self._x
        dx = (x - prev) / dt
        a_d = _alpha(self.settings.derivative_cutoff_hz, dt)
        dx_hat = a_d * dx + (1.0 - a_d) * self._dx
        if restart:
            dx_hat = np.where(fresh, 0.0, dx_hat)
        cutoff = self.settings.min_cutoff_hz + self.beta * np.abs(dx_hat)
        a = _alpha(cutoff, dt)
        out = a * x + (1.0 - a) * prev
        finite = np.isfinite(dx_hat)
        self._x, self._dx, self._t = out, dx_hat if finite.all() else np.where(finite, dx_hat, 0.0), float(t)
        return out.copy()
