"""The session driver of the simulated glove: :class:`GloveSimulator` turns poses into readings.

It joins the parts in the order the package docstring gives: the layout's weights as this
wearing places them, the response model (stretch, strain, capacitance, cross-talk), then over a
recording's timestamps creep, warm-up, drift, noise, the converter and faults.  Its parameters
serialise with :meth:`GloveSimulator.to_dict` for recording metadata.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from functools import cached_property

import numpy as np
from scipy.signal import lfilter, lfilter_zi

from ... import conventions as cv
from ...hand.kinematics import check_dofs
from ...hand.model import HandModel
from ...values import frozen_array
from .electronics import GloveAdc, GloveNoise, SensorFault
from .layout import SensorLayout
from .response import (
    _IS_FLEXION,
    BEND_SIGN,
    EPSILON_0_PF_PER_MM,
    GloveFit,
    StretchResponse,
    _reference_span,
    _softplus,
    joint_levers_mm,
    knuckle_span_mm,
)
from .wear import GloveWear


@dataclass(frozen=True)
class GloveSimulator:
    """A stretch-sensing glove: its layout, sensor physics, fit, noise and converter.

    Use :meth:`readings` for realistic sensor data and :meth:`clean_readings` for the noise-free
    static response (tests, ground truth).
    """

    layout: SensorLayout = field(default_factory=SensorLayout.default)
    response: StretchResponse = StretchResponse()
    fit: GloveFit = GloveFit()
    noise: GloveNoise = GloveNoise()
    adc: GloveAdc = GloveAdc()
    cross_talk: float = 0.02
    cross_talk_radius_mm: float = 22.0
    cross_talk_decay_mm: float = 15.0

    def __post_init__(self):
        if self.cross_talk < 0 or self.cross_talk_radius_mm < 0 or self.cross_talk_decay_mm <= 0:
            raise ValueError("cross-talk parameters must be non-negative (decay positive)")
        if not (self.adc.full_scale_pf > 0 and 1 <= self.adc.bits <= 32):
            raise ValueError(f"bad converter: {self.adc}")

    @classmethod
    def smart_textile(cls) -> GloveSimulator:
        """The default glove sitting, responding and read as the smart-textile glove
        (``docs/simulator.md``): :meth:`GloveFit.smart_textile`, a response linear in the strain
        (that glove's subjects read as one affine of one another), :meth:`GloveNoise.smart_textile`;
        wear it with :meth:`~handfusion.sim.glove.WearSpread.smart_textile`."""
        linear = StretchResponse(quadratic=0.0, saturation_strain=1e6)
        return cls(response=linear, fit=GloveFit.smart_textile(), noise=GloveNoise.smart_textile())

    @property
    def n_sensors(self) -> int:
        return len(self.layout)

    @cached_property
    def rest_capacitance_pf(self) -> np.ndarray:
        """``(S,)`` pF: ``C0`` of each unstretched sensor."""
        area = self.layout.lengths * self.layout.widths
        return frozen_array(EPSILON_0_PF_PER_MM * self.response.permittivity * area / self.response.dielectric_mm)

    @cached_property
    def cross_talk_matrix(self) -> np.ndarray:
        """``(S, S)`` mixing matrix: identity plus ``cross_talk * exp(-d / decay)`` for neighbours within the radius."""
        p = self.layout.positions
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        near = (d <= self.cross_talk_radius_mm) & ~np.eye(len(p), dtype=bool)
        m = np.where(near, self.cross_talk * np.exp(-d / self.cross_talk_decay_mm), 0.0)
        return frozen_array(np.eye(len(p)) + m)

    def user_fit(self, model: HandModel) -> tuple[float, float]:
        """``(coupling, prestrain)`` of the glove on ``model``'s hand."""
        f = self.fit
        fit = knuckle_span_mm(model) / _reference_span(float(f.glove_breadth_mm))
        coupling = float(np.clip(f.coupling + f.coupling_per_fit * (fit - 1.0), *f.coupling_limits))
        prestrain = float(np.clip(f.prestrain + f.prestrain_per_fit * (fit - 1.0), 0.0, f.max_prestrain))
        return coupling, prestrain

    def effective_weights(self, wear: GloveWear) -> np.ndarray:
        """``(S, 20)`` the layout's weights as this wearing's sensor placement sees them."""
        u = (wear.shift_mm / self.layout.lengths)[:, None]
        return self.layout.weights * np.exp(2.0 * self.layout.level_offsets * u - 2.0 * u * u)

    # ------------------------------------------------------------------ model stages

    def joint_stretch_mm(self, dofs, model: HandModel) -> np.ndarray:
        """``(..., 20)`` mm skin stretch over each articulation DOF's joint."""
        art = check_dofs(dofs)[..., cv.ARTICULATION]
        r = self.response
        x = art * BEND_SIGN
        k = r.bend_sharpness
        bend = r.hyperextension_slope * x + (1.0 - r.hyperextension_slope) * (_softplus(x, k) - math.log(2.0) / k)
        return joint_levers_mm(model) * np.where(_IS_FLEXION, bend, x)

    def strain(self, dofs, model: HandModel, wear: GloveWear) -> np.ndarray:
        """``(..., S)`` sensor strain (dimensionless, before the slack floor)."""
        self._check_wear(wear)
        coupling, prestrain = self.user_fit(model)
        stretch = self.joint_stretch_mm(dofs, model) @ self.effective_weights(wear).T
        pulled = coupling * wear.gain
        return pulled * stretch / self.layout.lengths + pulled * self.fit.rest_strain + prestrain + wear.prestrain

    def capacitance_from_strain(self, strain, wear: GloveWear) -> np.ndarray:
        """``(..., S)`` pF: the static response including cross-talk, without noise."""
        r = self.response
        eps = _softplus(np.asarray(strain, float), r.slack_sharpness)
        s = r.saturation_strain
        response = s * np.tanh((eps + r.quadratic * eps * eps) / s)
        c0 = self.rest_capacitance_pf
        c = c0 * (1.0 + r.gauge * response + wear.offset)
        return c @ self.cross_talk_matrix.T

    def clean_readings(self, dofs, model: HandModel, wear: GloveWear | None = None) -> np.ndarray:
        """``(..., S)`` float64 pF: the static, noise-free response to ``dofs (..., N_DOF)``.

        No creep, warm-up, drift, noise, clipping or quantisation: a pure function of the pose,
        the hand and the wearing (nominal if ``wear`` is None).
        """
        wear = GloveWear.nominal(self.n_sensors) if wear is None else wear
        return self.capacitance_from_strain(self.strain(dofs, model, wear), wear)

    def readings(
        self, dofs, model: HandModel, wear: GloveWear, rng: np.random.Generator, timestamps, faults: Sequence[SensorFault] = ()
    ) -> np.ndarray:
        """``(n, S)`` float32 pF: what the glove reports for ``dofs (n, N_DOF)`` at ``timestamps (n,)`` s.

        One call is one continuous recording: drift starts at 0 at ``timestamps[0]``; the creep
        filter assumes near-uniform sampling (it uses the median interval).  The same inputs and
        the same ``rng`` state give the same readings bit for bit.
        """
        dofs = check_dofs(dofs)
        t = np.asarray(timestamps, float)
        if dofs.ndim != 2 or t.shape != dofs.shape[:1]:
            raise ValueError(f"readings need dofs (n, N_DOF) and timestamps (n,), got {dofs.shape} and {t.shape}")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            raise ValueError("timestamps must increase strictly")
        n, s = len(t), self.n_sensors
        eps = self.strain(dofs, model, wear)
        noise = self.noise
        if noise.creep > 0 and n > 1:
            a = math.exp(-float(np.median(np.diff(t))) / noise.creep_tau_s)
            b, den = [1.0 - a], [1.0, -a]
            lagged, _ = lfilter(b, den, eps, axis=0, zi=lfilter_zi(b, den)[:, None] * eps[:1])
            eps = (1.0 - noise.creep) * eps + noise.creep * lagged
        c = self.capacitance_from_strain(eps, wear)
        c0 = self.rest_capacitance_pf
        since_donned = np.maximum(t - wear.donned_s, 0.0)[:, None]
        c = c * (1.0 + wear.warmup * (1.0 - np.exp(-since_donned / wear.warmup_tau_s)))
        # Random-walk drift: independent increments with variance q dt, 0 at the first sample.
        dt = np.diff(t, prepend=t[:1])[:, None]
        q = (noise.drift_per_sqrt_min * c0) ** 2 / 60.0
        steps = rng.standard_normal((n, s)) * np.sqrt(q * dt)
        c = c + np.cumsum(steps, axis=0) + noise.white_pf * rng.standard_normal((n, s))
        codes = np.clip(np.rint(c / self.adc.lsb_pf), 0, 2**self.adc.bits - 1)
        out = codes * self.adc.lsb_pf
        for fault in faults:
            i = self._sensor_index(fault.sensor)
            during = (t >= fault.start_s) & (t < fault.end_s)
            if not during.any():
                continue
            if fault.kind == "dead":
                value = 0.0
            elif fault.kind == "saturated":
                value = self.adc.full_scale_pf
            elif fault.value_pf is not None:
                value = self.adc.lsb_pf * np.clip(np.rint(fault.value_pf / self.adc.lsb_pf), 0, 2**self.adc.bits - 1)
            else:
                first = int(np.argmax(during))
                value = out[max(first - 1, 0), i]
            out[during, i] = value
        return out.astype(np.float32)

    # ------------------------------------------------------------------ helpers

    def _check_wear(self, wear: GloveWear):
        if not isinstance(wear, GloveWear) or len(wear) != self.n_sensors:
            raise ValueError(f"wear must be a GloveWear for {self.n_sensors} sensors, got {wear!r}")

    def _sensor_index(self, sensor) -> int:
        if isinstance(sensor, str):
            if sensor not in self.layout.index:
                raise ValueError(f"no sensor named {sensor!r} in the layout")
            return self.layout.index[sensor]
        i = int(sensor)
        if not 0 <= i < self.n_sensors:
            raise ValueError(f"sensor index {i} out of range for {self.n_sensors} sensors")
        return i

    def to_dict(self) -> dict:
        """JSON-able parameters (layout included) for recording metadata."""
        return {
            "layout": self.layout.to_dict(),
            "response": asdict(self.response),
            "fit": asdict(self.fit),
            "noise": asdict(self.noise),
            "adc": asdict(self.adc),
            "cross_talk": self.cross_talk,
            "cross_talk_radius_mm": self.cross_talk_radius_mm,
            "cross_talk_decay_mm": self.cross_talk_decay_mm,
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> GloveSimulator:
        fit = dict(d["fit"])
        fit["coupling_limits"] = tuple(fit["coupling_limits"])
        return cls(
            layout=SensorLayout.from_dict(d["layout"]),
            response=StretchResponse(**d["response"]),
            fit=GloveFit(**fit),
            noise=GloveNoise(**d["noise"]),
            adc=GloveAdc(**d["adc"]),
            cross_talk=d["cross_talk"],
            cross_talk_radius_mm=d["cross_talk_radius_mm"],
            cross_talk_decay_mm=d["cross_talk_decay_mm"],
        )
