"""The sensor response model: skin stretch over a joint, the glove's fit on a hand, strain to
capacitance.

It owns the physics parameters (:class:`StretchResponse`: dielectric, gauge, stiffening,
saturation, the slack floor; :class:`GloveFit`: coupling and pre-strain as a function of hand
size) and the hand measures they use (:func:`knuckle_span_mm`, :func:`joint_levers_mm`,
:data:`BEND_SIGN`).  :class:`~handfusion.sim.glove.simulator.GloveSimulator` applies them.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ... import conventions as cv
from ...hand.model import HandModel, default_hand

#: Vacuum permittivity, pF/mm.
EPSILON_0_PF_PER_MM = 8.8541878128e-3

_ART_KIND = np.array([cv.DOFS[i].kind for i in cv.ARTICULATION])
_IS_FLEXION = _ART_KIND == "flexion"
#: ``(20,)`` the sign that bends each articulation DOF towards the palm (thumb flexions: -1).
BEND_SIGN = np.array(
    [-1.0 if (n.startswith("thumb") and k == "flexion") else 1.0 for n, k in zip(cv.ARTICULATION_NAMES, _ART_KIND)]
)


def _joint_centre(dof_name: str) -> str:
    """The H_G centre at the joint a DOF bends (its radius is the skin's bending radius)."""
    digit, joint = dof_name.split("_")[:2]
    if digit == "thumb":
        return {"cmc": "thumb_base", "mcp": "thumb_bottom", "ip": "thumb_middle"}[joint]
    return f"{digit}_" + {"mcp": "base", "pip": "bottom", "dip": "middle"}[joint]


_JOINT_CENTRES: tuple[str, ...] = tuple(_joint_centre(n) for n in cv.ARTICULATION_NAMES)


def _softplus(x, sharpness):
    """Smooth ``max(x, 0)``: ``log(1 + exp(s x)) / s``."""
    return np.logaddexp(0.0, sharpness * x) / sharpness


@dataclass(frozen=True)
class StretchResponse:
    """Sensor physics: strain to capacitance.

    ``C0 = EPSILON_0 * permittivity * length * width / dielectric_mm`` (pF); the response to strain
    ``eps`` (after a soft floor at 0, sharpness ``slack_sharpness``) is
    ``s tanh((eps + quadratic eps^2) / s)`` with ``s = saturation_strain``, and
    ``C = C0 (1 + gauge * response)``.  Skin stretch: bending slope 1, hyperextension slope
    ``hyperextension_slope``, blended over about ``1 / bend_sharpness`` rad.
    """

    permittivity: float = 2.8
    dielectric_mm: float = 0.1
    gauge: float = 1.0
    quadratic: float = 0.2
    saturation_strain: float = 1.2
    slack_sharpness: float = 60.0
    hyperextension_slope: float = 0.3
    bend_sharpness: float = 20.0


@dataclass(frozen=True)
class GloveFit:
    """How the glove sits on a hand of a given size (the per-user part of the calibration).

    ``fit`` = the hand's knuckle span over that of a ``glove_breadth_mm`` default hand.  Skin-to-
    sensor coupling ``clip(coupling + coupling_per_fit (fit - 1), *coupling_limits)``; pre-strain
    ``clip(prestrain + prestrain_per_fit (fit - 1), 0, max_prestrain)``, added to the strain as it
    is.  ``rest_strain``: a pre-stretch that the coupling and the wear's gain scale as they scale the
    skin's stretch (a sensor held stretched by the fabric it is sewn into, pulled as far as the
    glove pulls it), so a looser fit lowers its rest level with its swing.
    """

    glove_breadth_mm: float = 85.0
    coupling: float = 0.9
    coupling_per_fit: float = 1.2
    coupling_limits: tuple[float, float] = (0.4, 1.0)
    prestrain: float = 0.04
    prestrain_per_fit: float = 0.4
    max_prestrain: float = 0.25
    rest_strain: float = 0.0

    @classmethod
    def smart_textile(cls) -> GloveFit:
        """How the smart-textile glove sits (``docs/simulator.md``): its subjects' rest levels move
        with their swing (each sensor's rest level above a pivot scales with the subject's gain, and
        lies a median 6.2 % above it), so the pre-strain is all ``rest_strain``."""
        return cls(prestrain=0.0, prestrain_per_fit=0.0, rest_strain=0.07)


def knuckle_span_mm(model: HandModel) -> float:
    """Index-to-pinky knuckle span including the knuckle radii, mm (a measure of hand breadth)."""
    idx = {n: i for i, n in enumerate(model.centre_names)}
    a, b = idx["index_base"], idx["pinky_base"]
    return float(np.linalg.norm(model.rest_centres[a] - model.rest_centres[b]) + model.radii[a] + model.radii[b])


@lru_cache(maxsize=8)
def _reference_span(breadth_mm: float) -> float:
    return knuckle_span_mm(default_hand("right", breadth_mm=breadth_mm))


def joint_levers_mm(model: HandModel) -> np.ndarray:
    """``(20,)`` mm: the skin's bending radius at each articulation DOF's joint (the model's radii)."""
    idx = {n: i for i, n in enumerate(model.centre_names)}
    return model.radii[[idx[c] for c in _JOINT_CENTRES]]
