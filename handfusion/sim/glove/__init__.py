"""A simulated capacitive stretch-sensing glove (44 sensors at 60 Hz, like Glauser et al. 2019).

The model, per frame and sensor, in the order it is applied:

1. **Skin stretch per joint** (mm): ``r_j * bend(theta_j)``, ``r_j`` the hand model's sphere radius
   at the joint (bigger hands stretch more).  Flexion: slope 1 when bending, a smaller slope
   (``hyperextension_slope``) when hyperextended, blended smoothly; the thumb bends towards the
   palm with *negative* flexion (conventions), so its flexions enter with the opposite sign.
   Abduction: linear in the angle (one side of the web stretches as the other relaxes).
2. **Sensor stretch**: ``sum_j w_ij * stretch_j`` with the layout's weights, perturbed per wear
   by where the sensor happens to sit over its joints (``GloveWear.shift_mm``).
3. **Strain**: ``coupling * gain_wear * stretch / length + prestrain``: the glove's fit on this hand
   (:class:`GloveFit`: a bigger hand fills the glove, transfers more skin stretch and pre-stretches
   the sensors) times the per-wear gain, plus the user's and the wear's pre-strain.  In
   :meth:`GloveSimulator.readings` the strain also lags the skin a little (fabric creep).
4. **Capacitance** (pF): a slack sensor buckles instead of compressing (soft floor at zero
   strain), the response stiffens mildly (``eps + q eps^2``) and saturates softly (``tanh``);
   ``C = C0 (1 + gauge * response) + offset``.  ``C0 = e0 er A / d`` from the sensor's electrode
   area; an incompressible elastomer plate capacitor stretched uniaxially has ``C ~ (1 + eps)``,
   so the gauge factor is 1.
5. **Cross-talk**: a sparse mixing matrix close to identity couples sensors whose centres lie
   within ``cross_talk_radius_mm`` (leakage between neighbouring electrodes and traces).
6. **Electronics** (:meth:`GloveSimulator.readings` only): warm-up gain drift after donning, a
   random-walk drift, white noise, clipping to the converter's range and 16-bit quantisation;
   optionally faulty sensors (:class:`SensorFault`).

Realistic numbers (the defaults; see each dataclass): silicone dielectric er = 2.8 (Ecoflex /
Dragon Skin datasheets report 2.7-2.9), 0.1 mm thick, electrodes 6-10 mm wide and 14-50 mm long,
so ``C0`` is about 20-125 pF; the strain of a fully bent finger reaches about 0.9 (silicone
sensors stretch past 100 %), so a sensor swings by tens of pF.  Converter: 0-250 pF on 16 bits (LSB 3.8 fF).  White noise 0.05 pF RMS per
sample; drift 1.5 % of ``C0`` per sqrt(minute) (about 1 pF after a minute); warm-up +1 % +- 0.5 %
over about 3 minutes as the glove reaches skin temperature.  Per wear: gain log-normal with
12 % per sensor and 5 % common spread, offsets 3 % of ``C0``, sensors sit 2 mm off their nominal
place along the digit.

Units: mm, rad, s; capacitances in pF.  Arrays are batch-first: frames on the first axis.

Its parts, by concern: ``layout`` (where the sensors sit), ``response`` (steps 1-5: stretch,
strain, capacitance, the fit on a hand), ``wear`` (what changes per donning), ``electronics``
(step 6: noise, drift, converter, faults) and ``simulator`` (:class:`GloveSimulator`, which
applies them in order).  The names below are the package's public ones.
"""

from .electronics import GloveAdc, GloveNoise, SensorFault
from .layout import N_SENSORS, SURFACES, Sensor, SensorLayout
from .response import BEND_SIGN, EPSILON_0_PF_PER_MM, GloveFit, StretchResponse, joint_levers_mm, knuckle_span_mm
from .simulator import GloveSimulator
from .wear import GloveWear, WearSpread

__all__ = [
    "N_SENSORS",
    "SURFACES",
    "EPSILON_0_PF_PER_MM",
    "BEND_SIGN",
    "Sensor",
    "SensorLayout",
    "StretchResponse",
    "GloveFit",
    "GloveNoise",
    "GloveAdc",
    "WearSpread",
    "GloveWear",
    "SensorFault",
    "GloveSimulator",
    "knuckle_span_mm",
    "joint_levers_mm",
]
