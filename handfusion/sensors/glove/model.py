"""Glove models: stretch-sensor readings ``(n, S)`` pF to joint angles ``(n, D)`` rad, with a
confidence per angle.

Every model here has the same shape, which :class:`~.calibration.GloveCalibrator` relies on:

1. **Checking and standardising** the readings: a reading that is not finite, or lies far outside
   what the sensor produced in training (a dead sensor reads about 0, a saturated one the
   converter's full scale), is flagged; the rest become ``z = (x - mean) / scale`` per sensor.
2. **Features** ``phi(z, ok) (n, F)``: model-specific, and defined whatever sensors are flagged
   (the ridge model imputes them from the others, the layout network masks them).
3. **A linear head**: ``angles = phi @ head_weight + head_bias``; and a linear variance head,
   ``log sigma^2 = phi @ logvar_weight + logvar_bias``, plus :attr:`GloveModel.impute_var` for each
   flagged sensor (the extra squared error of each output when that sensor is missing), and never
   below ``flagged_share^2`` times the output's own spread (nothing usable: the prior).

Calibration refits an input affine ``z -> gain * z + offset`` and the head, so the models also
give the Jacobian of the head's output with respect to ``z`` (:meth:`GloveModel.output_jacobian`).

Confidence is ``exp(-(sigma / CONFIDENCE_SCALE_RAD)^2 / 2)``: 1 for a sure angle, about 0.6 for
one expected to be 6 degrees off, 0 when unavailable.

Two models: :class:`RidgeGloveModel` (standardised readings and their squares, closed-form ridge;
generic in the number of sensors and outputs) and :class:`LayoutGloveModel` (a small network over
the sensors' neighbourhoods on the glove; numpy inference, trained with torch by
:mod:`.train`).  Both save to and load from one ``.npz`` file (:func:`load_glove_model`).
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from functools import cached_property
from pathlib import Path
from typing import ClassVar

import numpy as np

from ... import conventions as cv
from ...errors import GloveModelError
from ...values import frozen_array
from .normalisation import SensorResponse, WearNormalisation

#: The predicted error (rad) at which confidence is ``exp(-1/2)`` (about 0.61).
CONFIDENCE_SCALE_RAD = float(np.radians(6.0))
#: The model that ships with the package (trained by ``handfusion train-glove --raw``): it reads raw pF.
DEFAULT_MODEL_PATH = Path(__file__).with_name("default_glove_model.npz")
#: The ridge baseline trained on the same data.
DEFAULT_RIDGE_PATH = Path(__file__).with_name("default_glove_ridge.npz")
#: The same recipe on per-wear normalised readings (``handfusion train-glove``): read a wear through
#: :meth:`GloveModel.for_wear`, or give it to the tracker, which follows the wear itself.
NORMALISED_MODEL_PATH = Path(__file__).with_name("normalised_glove_model.npz")
NORMALISED_RIDGE_PATH = Path(__file__).with_name("normalised_glove_ridge.npz")
FILE_FORMAT = "handfusion.glove_model"
FILE_VERSION = 1
#: Sensor-check codes (:attr:`SensorCheck.code`).
OK, MISSING, DEAD, SATURATED = 0, 1, 2, 3
FAULT_NAMES = {MISSING: "missing", DEAD: "dead", SATURATED: "saturated"}
#: Frames per block in batched inference (keeps the working set in cache).
BLOCK_FRAMES = 4096


def confidence_from_sigma(sigma) -> np.ndarray:
    """Confidence in [0, 1] from the predicted error ``sigma`` (rad, 1 sd)."""
    s = np.asarray(sigma, float) / CONFIDENCE_SCALE_RAD
    return np.exp(-0.5 * s * s)


# --------------------------------------------------------------------------- values


@dataclass(frozen=True, eq=False)
class SensorCheck:
    """Which readings can be used.

    Attributes:
        code: ``(n, S)`` int8: :data:`OK`, :data:`MISSING` (not finite), :data:`DEAD` (far below the
            sensor's range) or :data:`SATURATED` (far above it).
        names: the sensors' names, ``(S,)``.
    """

    code: np.ndarray
    names: tuple[str, ...]

    @cached_property
    def ok(self) -> np.ndarray:
        """``(n, S)`` bool, the usable readings."""
        return self.code == OK

    @cached_property
    def all_ok(self) -> bool:
        """Whether every reading is usable (the common case, which skips the flags' arithmetic)."""
        return bool(self.ok.all())

    @property
    def bad_sensors(self) -> tuple[str, ...]:
        """Names of the sensors flagged in any frame, in reading order."""
        if self.all_ok:
            return ()
        return tuple(self.names[i] for i in np.flatnonzero((self.code != OK).any(axis=0)))

    @property
    def faults(self) -> dict[str, str]:
        """``{sensor: "missing" | "dead" | "saturated"}``: each flagged sensor's most frequent fault."""
        out = {}
        if self.all_ok:
            return out
        for i in np.flatnonzero((self.code != OK).any(axis=0)):
            counts = np.bincount(self.code[:, i], minlength=4)[1:]
            out[self.names[i]] = FAULT_NAMES[int(np.argmax(counts)) + 1]
        return out


@dataclass(frozen=True, eq=False)
class GloveEstimate:
    """What a glove model says about some frames.

    Attributes:
        angles: ``(n, D)`` rad (the 20 articulation DOFs for the reference glove).
        confidence: ``(n, D)`` in [0, 1].
        sigma: ``(n, D)`` rad, the predicted error (1 sd) the confidence comes from.
        sensor_ok: ``(n, S)`` bool, the readings that were used.
        bad_sensors: names of the sensors flagged in any frame (imputed or masked, never used).
        faults: ``{sensor: kind}`` for the flagged sensors.
    """

    angles: np.ndarray
    confidence: np.ndarray
    sigma: np.ndarray
    sensor_ok: np.ndarray
    bad_sensors: tuple[str, ...] = ()
    faults: Mapping[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.angles)


# --------------------------------------------------------------------------- the common model


@dataclass(frozen=True, eq=False, kw_only=True)
class GloveModel:
    """Readings ``(n, S)`` pF to angles ``(n, D)`` rad through features and a linear head.

    Attributes (``S`` sensors, ``D`` outputs, ``F`` features):
        sensor_names, output_names: ``(S,)`` and ``(D,)`` names.
        input_mean, input_scale: ``(S,)`` pF, the standardisation.
        reading_limits: ``(S, 2)`` pF, the plausible range of each sensor; outside it a reading is
            flagged dead (below) or saturated (above).
        head_weight, head_bias: ``(F, D)``, ``(D,)`` the last linear layer (rad).
        logvar_weight, logvar_bias: ``(F, D)``, ``(D,)`` the variance head (log rad^2).
        impute_var: ``(S, D)`` rad^2, extra squared error of each output when a sensor is flagged.
        output_range: ``(D, 2)`` rad, the outputs' typical range (1st and 99th percentiles in training).
        calib_weight, calib_bias, calib_logvar_weight, calib_logvar_bias: the **calibration heads**,
            shaped like the heads: trained on readings normalised per wearing (each training
            wearing's input affine fitted against the truth), so that they are exact for a
            wearing whose input affine is known.  Calibration fits that affine; uncalibrated use
            keeps the heads above, trained on the raw readings of all wearings.
        offset_sd: ``(S,)`` the spread (sd) of the wearings' input offsets in training, in
            standardised units (0 if unknown): how far a sensor's offset wanders between wearings
            and over time, which calibration uses to foresee drift.
        wear_normalisation_pf: ``(S, 2)`` pF, set when the model reads **per-wear normalised**
            readings (:mod:`.normalisation`; ``input_mean``, ``input_scale`` and ``reading_limits``
            are then in normalised units): the training wears' median midrange and range of each
            sensor (:meth:`population_normalisation`, what a wear is taken for until its own motion
            is seen).  :meth:`for_wear` gives the model for one wear in pF.
        response_weight, response_angles, response_spread: with a per-wear normalised model, the
            training wears' :class:`~.normalisation.SensorResponse` (:meth:`sensor_response`, its
            :meth:`~.normalisation.SensorResponse.to_arrays`), or None: what lets a labelled window
            of a few seconds give a wear's normalisation (:meth:`~.normalisation.WearNormalisation.from_labels`).
        info: JSON-able notes (how it was trained).
    """

    sensor_names: tuple[str, ...]
    output_names: tuple[str, ...]
    input_mean: np.ndarray
    input_scale: np.ndarray
    reading_limits: np.ndarray
    head_weight: np.ndarray
    head_bias: np.ndarray
    logvar_weight: np.ndarray
    logvar_bias: np.ndarray
    impute_var: np.ndarray
    output_range: np.ndarray
    calib_weight: np.ndarray
    calib_bias: np.ndarray
    calib_logvar_weight: np.ndarray
    calib_logvar_bias: np.ndarray
    offset_sd: np.ndarray
    wear_normalisation_pf: np.ndarray | None = None
    response_weight: np.ndarray | None = None
    response_angles: np.ndarray | None = None
    response_spread: np.ndarray | None = None
    info: Mapping = field(default_factory=dict)

    kind: ClassVar[str] = "base"
    #: Arrays stored in float32 (large network weights); the rest stay float64.
    _float32: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self):
        object.__setattr__(self, "sensor_names", tuple(str(s) for s in self.sensor_names))
        object.__setattr__(self, "output_names", tuple(str(s) for s in self.output_names))
        s, d = len(self.sensor_names), len(self.output_names)
        if s < 1 or d < 1:
            raise GloveModelError(f"a glove model needs sensors and outputs, got {s} and {d}")
        for f in fields(self):
            if f.name in ("sensor_names", "output_names", "info"):
                continue
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray) or isinstance(value, (list, tuple)):
                dtype = np.float32 if f.name in self._float32 else (int if f.name in self._int_arrays() else float)
                object.__setattr__(self, f.name, frozen_array(value, dtype))
        f_dim = self.head_weight.shape[0] if self.head_weight.ndim == 2 else -1
        for name, shape in (
            ("input_mean", (s,)),
            ("input_scale", (s,)),
            ("reading_limits", (s, 2)),
            ("head_weight", (f_dim, d)),
            ("head_bias", (d,)),
            ("logvar_weight", (f_dim, d)),
            ("logvar_bias", (d,)),
            ("impute_var", (s, d)),
            ("output_range", (d, 2)),
            ("calib_weight", (f_dim, d)),
            ("calib_bias", (d,)),
            ("calib_logvar_weight", (f_dim, d)),
            ("calib_logvar_bias", (d,)),
            ("offset_sd", (s,)),
        ):
            if getattr(self, name).shape != shape:
                raise GloveModelError(f"{type(self).__name__}.{name} must have shape {shape}, got {getattr(self, name).shape}")
        if self.wear_normalisation_pf is not None and self.wear_normalisation_pf.shape != (s, 2):
            raise GloveModelError(
                f"{type(self).__name__}.wear_normalisation_pf must have shape {(s, 2)}, got {self.wear_normalisation_pf.shape}"
            )
        response = (self.response_weight, self.response_angles, self.response_spread)
        if any(a is not None for a in response):
            shapes = tuple(None if a is None else a.shape for a in response)
            if shapes != ((2 * d + 1, s), (d, 2), (s + 1, 2)):
                raise GloveModelError(
                    f"{type(self).__name__}: response_weight, response_angles and response_spread must have "
                    f"shapes {(2 * d + 1, s)}, {(d, 2)} and {(s + 1, 2)}, got {shapes}"
                )
        if not np.all(self.input_scale > 0):
            raise GloveModelError("input_scale must be positive")
        self._check()

    @classmethod
    def _int_arrays(cls) -> tuple[str, ...]:
        return ()

    def _check(self) -> None:
        """Model-specific shape checks."""

    # ------------------------------------------------------------------ sizes

    @property
    def n_sensors(self) -> int:
        return len(self.sensor_names)

    @property
    def n_outputs(self) -> int:
        return len(self.output_names)

    @property
    def n_features(self) -> int:
        return self.head_weight.shape[0]

    @property
    def prior_var(self) -> np.ndarray:
        """``(D,)`` rad^2: each output's spread in training (from its 1-99 % range)."""
        return ((self.output_range[:, 1] - self.output_range[:, 0]) / 4.65) ** 2

    @property
    def n_parameters(self) -> int:
        return sum(getattr(self, f.name).size for f in fields(self) if isinstance(getattr(self, f.name), np.ndarray))

    @property
    def wear_normalised(self) -> bool:
        """Whether the model reads per-wear normalised readings (then use :meth:`for_wear`)."""
        return self.wear_normalisation_pf is not None

    def population_normalisation(self):
        """The training wears' median :class:`WearNormalisation` (per-wear normalised models)."""
        if not self.wear_normalised:
            raise GloveModelError("this glove model reads raw readings; it has no per-wear normalisation")
        return WearNormalisation(self.wear_normalisation_pf[:, 0], self.wear_normalisation_pf[:, 1])

    def sensor_response(self) -> SensorResponse | None:
        """The training wears' :class:`~.normalisation.SensorResponse`, or None if the model has none."""
        if self.response_weight is None:
            return None
        return SensorResponse.from_arrays(self.response_weight, self.response_angles, self.response_spread)

    def with_response(self, response: SensorResponse) -> GloveModel:
        """This model carrying ``response`` (for :meth:`sensor_response`)."""
        arrays = response.to_arrays()
        return replace(self, response_weight=arrays["weight"], response_angles=arrays["angles"], response_spread=arrays["spread"])

    def for_wear(self, normalisation) -> GloveModel:
        """This per-wear normalised model for one wear: a model that reads that wear's pF.

        ``normalisation`` is the wear's :class:`~.normalisation.WearNormalisation`; its faulty
        sensors are always flagged (left out: imputed or masked like a dead sensor).
        """
        if not self.wear_normalised:
            raise GloveModelError("this glove model reads raw readings; for_wear needs a per-wear normalised model")
        if normalisation.n_sensors != self.n_sensors:
            raise GloveModelError(f"the normalisation is for {normalisation.n_sensors} sensors, the model for {self.n_sensors}")
        use = normalisation.usable
        mid = np.where(use, normalisation.midrange_pf, 0.0)
        span = np.where(use, normalisation.range_pf, 1.0)
        # u = (x - mid) / span and z = (u - mean) / scale: z = (x - (mid + mean span)) / (span scale).
        limits = np.where(use[:, None], mid[:, None] + span[:, None] * self.reading_limits, [np.inf, -np.inf])
        return replace(
            self,
            input_mean=mid + self.input_mean * span,
            input_scale=span * self.input_scale,
            reading_limits=limits,
            wear_normalisation_pf=None,
        )

    # ------------------------------------------------------------------ readings

    def check(self, readings) -> SensorCheck:
        """Flag unusable readings in ``readings (n, S)`` pF (raises ``GloveModelError`` on a wrong shape)."""
        x = self._as_readings(readings)
        code = np.zeros(x.shape, np.int8)
        code[x < self.reading_limits[:, 0]] = DEAD  # comparisons with NaN are False, without a warning
        code[x > self.reading_limits[:, 1]] = SATURATED
        code[~np.isfinite(x)] = MISSING
        return SensorCheck(code, self.sensor_names)

    def standardise(self, readings) -> tuple[np.ndarray, SensorCheck]:
        """``z (n, S)`` standardised readings (0 where flagged) and the :class:`SensorCheck`."""
        if self.wear_normalised:
            # Raw pF read as normalised ones would give angles without meaning.
            raise GloveModelError(
                "this glove model reads per-wear normalised readings: read a wear through "
                "model.for_wear(WearNormalisation.from_readings(readings of the wear)), let the Tracker "
                "follow the wear, or use a model on raw readings (GloveModel.default())"
            )
        x = self._as_readings(readings)
        check = self.check(x)
        z = ((x if check.all_ok else np.where(check.ok, x, self.input_mean)) - self.input_mean) / self.input_scale
        return z, check

    def _as_readings(self, readings) -> np.ndarray:
        x = np.asarray(readings, dtype=float)
        if x.ndim == 1:
            x = x[None]
        if x.ndim != 2 or x.shape[1] != self.n_sensors:
            raise GloveModelError(f"this glove model expects readings (n, {self.n_sensors}) pF, got shape {np.shape(readings)}")
        return x

    # ------------------------------------------------------------------ model-specific

    def features(self, z, ok) -> np.ndarray:
        """``(n, F)`` features of standardised readings ``z (n, S)`` with usable entries ``ok (n, S)``."""
        raise NotImplementedError

    def output_jacobian(self, z, ok, weight) -> np.ndarray:
        """``(n, D', S)``: the derivative of ``features(z, ok) @ weight (F, D')`` with respect to ``z``.

        Zero for flagged entries (they do not enter the features).
        """
        raise NotImplementedError

    # ------------------------------------------------------------------ prediction

    def predict(self, readings) -> GloveEstimate:
        """Angles and confidence for ``readings (n, S)`` pF with the base (uncalibrated) head."""
        z, check = self.standardise(readings)
        return self.estimate(z, check)

    def estimate(
        self, z, check: SensorCheck, head_weight=None, head_bias=None, sigma_scale=None, calibrated: bool = False, extra_var=None
    ) -> GloveEstimate:
        """:meth:`predict` on standardised readings, optionally with another head, a scale ``(D,)`` on
        the variance head's sd and an extra variance ``(D,)`` rad^2.

        ``calibrated`` selects the calibration heads' defaults and variance head (readings already
        normalised by this wearing's input affine).
        """
        if calibrated:
            w0, b0, lw, lb = self.calib_weight, self.calib_bias, self.calib_logvar_weight, self.calib_logvar_bias
        else:
            w0, b0, lw, lb = self.head_weight, self.head_bias, self.logvar_weight, self.logvar_bias
        w = w0 if head_weight is None else head_weight
        b = b0 if head_bias is None else head_bias
        ok = check.ok
        n, d = len(z), self.n_outputs
        if n <= BLOCK_FRAMES:  # one block (a tick's frame): no copies
            features = self.features(z, ok)
            angles, logvar = features @ w + b, features @ lw + lb
        else:
            angles, logvar = np.empty((n, d)), np.empty((n, d))
            for lo in range(0, n, BLOCK_FRAMES):  # blocks of frames, each vectorised
                hi = min(lo + BLOCK_FRAMES, n)
                features = self.features(z[lo:hi], ok[lo:hi])
                angles[lo:hi], logvar[lo:hi] = features @ w + b, features @ lw + lb
        var = np.exp(np.clip(logvar, -30.0, 10.0))
        if sigma_scale is not None:
            var = var * np.asarray(sigma_scale, float) ** 2
        if extra_var is not None:
            var = var + np.asarray(extra_var, float)
        if not check.all_ok:
            var = var + (~ok).astype(float) @ self.impute_var
            # With most sensors gone the estimate falls back on the prior: the outputs' own spread.
            flagged = 1.0 - ok.mean(axis=1, keepdims=True)
            var = np.maximum(var, flagged**2 * self.prior_var)
        sigma = np.sqrt(var)
        return GloveEstimate(angles, confidence_from_sigma(sigma), sigma, ok, check.bad_sensors, check.faults)

    # ------------------------------------------------------------------ files

    def save(self, path) -> Path:
        """Write the model to ``path`` (``.npz``); returns the path."""
        path = Path(path)
        arrays = {f.name: getattr(self, f.name) for f in fields(self) if isinstance(getattr(self, f.name), np.ndarray)}
        meta = {
            "format": FILE_FORMAT,
            "version": FILE_VERSION,
            "kind": self.kind,
            "sensor_names": list(self.sensor_names),
            "output_names": list(self.output_names),
            "info": dict(self.info),
            "scalars": {
                f.name: getattr(self, f.name)
                for f in fields(self)
                if isinstance(getattr(self, f.name), (bool, int, float)) and f.name != "info"
            },
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as fh:
            np.savez_compressed(fh, meta=np.array(json.dumps(meta)), **arrays)
        return path

    @classmethod
    def default(cls, normalised: bool = False) -> GloveModel:
        """The model shipped with the package for the 44-sensor reference glove: on raw readings, or
        with ``normalised`` the one on per-wear normalised readings.

        ``GloveModel.default()`` and ``LayoutGloveModel.default()`` give the layout network,
        ``RidgeGloveModel.default()`` the ridge baseline.
        """
        return _default_model("ridge" if cls.kind == "ridge" else "layout", normalised)


@dataclass(frozen=True, eq=False, kw_only=True)
class RidgeGloveModel(GloveModel):
    """Ridge regression on standardised readings and, with ``square``, their squares.

    Features ``[z, z^2]`` (``F = 2 S``) or ``z`` (``F = S``).  A flagged reading is imputed from the
    others by its Gaussian conditional mean under the training data's ``precision (S, S)``
    (inverse covariance of ``z``).  Generic in the number of sensors and outputs.
    """

    precision: np.ndarray
    square: bool = True

    kind: ClassVar[str] = "ridge"

    def _check(self) -> None:
        s = self.n_sensors
        if self.precision.shape != (s, s):
            raise GloveModelError(f"RidgeGloveModel.precision must have shape {(s, s)}, got {self.precision.shape}")
        if self.n_features != (2 * s if self.square else s):
            raise GloveModelError(
                f"RidgeGloveModel with square={self.square} needs {2 * s if self.square else s} features, got {self.n_features}"
            )

    def impute(self, z, ok) -> np.ndarray:
        """``z`` with flagged entries replaced by their conditional mean given the usable ones."""
        z = np.array(z, float)
        bad = ~np.asarray(ok, bool)
        if not bad.any():
            return z
        rows = np.flatnonzero(bad.any(axis=1))
        patterns, which = np.unique(bad[rows], axis=0, return_inverse=True)
        q = self.precision
        for k, pattern in enumerate(patterns):  # distinct sets of flagged sensors, each vectorised
            b, o = np.flatnonzero(pattern), np.flatnonzero(~pattern)
            r = rows[which.ravel() == k]
            if len(o) == 0:
                z[np.ix_(r, b)] = 0.0
                continue
            z[np.ix_(r, b)] = -np.linalg.solve(q[np.ix_(b, b)], q[np.ix_(b, o)] @ z[np.ix_(r, o)].T).T
        return z

    def features(self, z, ok) -> np.ndarray:
        z = self.impute(z, ok)
        return np.concatenate([z, z * z], axis=1) if self.square else z

    def output_jacobian(self, z, ok, weight) -> np.ndarray:
        s = self.n_sensors
        weight = np.asarray(weight, float)
        jac = np.broadcast_to(weight[:s].T[None], (len(z), weight.shape[1], s)).copy()
        if self.square:
            jac += 2.0 * self.impute(z, ok)[:, None, :] * weight[s:].T[None]
        return jac * np.asarray(ok, float)[:, None, :]


@dataclass(frozen=True, eq=False, kw_only=True)
class LayoutGloveModel(GloveModel):
    """A small network over the sensors' neighbourhoods on the glove (numpy inference).

    Each sensor ``s`` is a node with two inputs, its standardised reading (0 when flagged) and a
    usable flag.  Layers (``C`` channels per node, ``H`` features):

    1. locally connected: node ``s`` sees its ``K`` nearest neighbours on the glove and itself,
       ``neighbours (S, K + 1)``, with its own weights ``w1 (S, 2 (K + 1), C)``, bias ``b1 (S, C)``;
    2. graph convolution: ``relu(h U^T + u + (A h) V^T + b2)`` with the row-normalised neighbour
       weights ``adjacency (S, S)`` from the sensors' distances, ``u2 (C, C)``, ``u2_bias (C,)``,
       ``v2 (C, C)`` shared by all nodes and a bias per node ``b2 (S, C)``;
    3. dense ``relu(flatten(h) fc^T + fc_bias)``, ``fc (H, S C)``: the features the linear head reads.

    ReLU after every layer.  The variance head sees the usable flags, so it has learnt how much
    each missing sensor costs; :attr:`impute_var` adds what it has not.
    """

    neighbours: np.ndarray
    adjacency: np.ndarray
    w1: np.ndarray
    b1: np.ndarray
    u2: np.ndarray
    u2_bias: np.ndarray
    v2: np.ndarray
    b2: np.ndarray
    fc: np.ndarray
    fc_bias: np.ndarray

    kind: ClassVar[str] = "layout"
    _float32: ClassVar[tuple[str, ...]] = ("adjacency", "w1", "b1", "u2", "u2_bias", "v2", "b2", "fc", "fc_bias")

    @classmethod
    def _int_arrays(cls) -> tuple[str, ...]:
        return ("neighbours",)

    def _check(self) -> None:
        s = self.n_sensors
        k1 = self.neighbours.shape[1] if self.neighbours.ndim == 2 else -1
        c = self.b1.shape[1] if self.b1.ndim == 2 else -1
        h = self.n_features
        for name, shape in (
            ("neighbours", (s, k1)),
            ("adjacency", (s, s)),
            ("w1", (s, 2 * k1, c)),
            ("b1", (s, c)),
            ("u2", (c, c)),
            ("u2_bias", (c,)),
            ("v2", (c, c)),
            ("b2", (s, c)),
            ("fc", (h, s * c)),
            ("fc_bias", (h,)),
        ):
            if getattr(self, name).shape != shape:
                raise GloveModelError(f"LayoutGloveModel.{name} must have shape {shape}, got {getattr(self, name).shape}")
        if self.neighbours.min() < 0 or self.neighbours.max() >= s:
            raise GloveModelError("LayoutGloveModel.neighbours must index the sensors")

    @property
    def channels(self) -> int:
        return self.b1.shape[1]

    @cached_property
    def _packed(self) -> dict:
        """The layers as float32 matrices in feature-major order (channel, sensor) for 2-D products.

        ``w1 (C S, 2 S)`` acts on the interleaved inputs ``[z_0 m_0 z_1 m_1 ...]``; ``fc (H, C S)``.
        """
        s, k1 = self.neighbours.shape
        c = self.channels
        dense = np.zeros((s, 2, s, c), np.float32)  # input sensor, input channel, node, channel
        w = self.w1.reshape(s, k1, 2, c)
        for k in range(k1):  # neighbour slots, not frames
            np.add.at(dense, (self.neighbours[:, k], slice(None), np.arange(s)), w[:, k])
        w1 = np.ascontiguousarray(dense.reshape(2 * s, s, c).transpose(2, 1, 0).reshape(c * s, 2 * s))
        fc = np.ascontiguousarray(self.fc.reshape(-1, s, c).transpose(0, 2, 1).reshape(-1, c * s))
        return {
            "w1": w1,
            "b1": np.ascontiguousarray(self.b1.T.reshape(c * s, 1)),
            "u2": self.u2,
            "v2": self.v2,
            "b2": np.ascontiguousarray((self.b2.T + self.u2_bias[:, None]).reshape(c, s, 1)),
            "adj": self.adjacency,
            "fc": fc,
            "fc_bias": self.fc_bias[:, None],
            "u2_t": np.ascontiguousarray(self.u2.T),
            "v2_t": np.ascontiguousarray(self.v2.T),
            "adj_t": np.ascontiguousarray(self.adjacency.T),
            "w1_z_t": np.ascontiguousarray(w1[:, 0::2].T),
            "fc_t": np.ascontiguousarray(fc.T),
        }

    def _forward(self, z, ok):
        """Feature-major activations ``h1, h2 (C, S, n)``, ``f (H, n)`` and the flags ``m (n, S)``."""
        p = self._packed
        n, s, c = len(z), self.n_sensors, self.channels
        m = np.asarray(ok, np.float32)
        x = np.empty((2 * s, n), np.float32)
        x[0::2] = (np.asarray(z, np.float32) * m).T
        x[1::2] = m.T
        h1 = p["w1"] @ x
        h1 += p["b1"]
        np.maximum(h1, 0.0, out=h1)
        h1 = h1.reshape(c, s, n)
        mixed = p["adj"] @ h1  # neighbours, one (S, S) product per channel
        h2 = (p["u2"] @ h1.reshape(c, s * n) + p["v2"] @ mixed.reshape(c, s * n)).reshape(c, s, n)
        h2 += p["b2"]
        np.maximum(h2, 0.0, out=h2)
        f = p["fc"] @ h2.reshape(c * s, n)
        f += p["fc_bias"]
        np.maximum(f, 0.0, out=f)
        return h1, h2, f, m

    def features(self, z, ok) -> np.ndarray:
        return self._forward(z, ok)[2].T.astype(float)

    def output_jacobian(self, z, ok, weight) -> np.ndarray:
        p = self._packed
        weight = np.asarray(weight, np.float32)
        n, s, c = len(z), self.n_sensors, self.channels
        d = weight.shape[1]
        out = np.empty((n, d, s))
        step = max(1, 16384 // max(d, 1))
        for lo in range(0, n, step):  # blocks of frames; the backward pass holds (C S, D block)
            h1, h2, f, m = self._forward(z[lo : lo + step], ok[lo : lo + step])
            b = f.shape[1]
            g = weight[:, :, None] * (f > 0)[:, None, :]  # (H, D, b): one cotangent per output and frame
            g = (p["fc_t"] @ g.reshape(-1, d * b)).reshape(c * s, d, b)
            g *= h2.reshape(c * s, 1, b) > 0
            g = g.reshape(c, s * d * b)
            back = (p["adj_t"] @ (p["v2_t"] @ g).reshape(c, s, d * b)).reshape(c, s * d * b)
            back += p["u2_t"] @ g
            back = back.reshape(c * s, d, b)
            back *= h1.reshape(c * s, 1, b) > 0
            gx = (p["w1_z_t"] @ back.reshape(c * s, d * b)).reshape(s, d, b)  # (S, D, b): the readings' inputs only
            out[lo : lo + step] = (gx * m.T[:, None, :]).transpose(2, 1, 0)
        return out


_KINDS = {cls.kind: cls for cls in (RidgeGloveModel, LayoutGloveModel)}


def load_glove_model(path, n_sensors: int | None = None) -> GloveModel:
    """Read a model written by :meth:`GloveModel.save`.

    Raises :class:`GloveModelError` if the file is missing or corrupt, or (with ``n_sensors``)
    if the model is for another number of sensors.
    """
    path = Path(path)
    if not path.is_file():
        raise GloveModelError(f"{path}: no such glove model file")
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {k: data[k] for k in data.files if k != "meta"}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError, json.JSONDecodeError) as exc:
        raise GloveModelError(f"{path}: not a readable glove model file ({type(exc).__name__}: {exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FILE_FORMAT:
        raise GloveModelError(
            f"{path}: not a handfusion glove model (format {meta.get('format') if isinstance(meta, dict) else None!r})"
        )
    if meta.get("version") != FILE_VERSION:
        raise GloveModelError(f"{path}: unsupported glove model version {meta.get('version')!r} (expected {FILE_VERSION})")
    cls = _KINDS.get(meta.get("kind"))
    if cls is None:
        raise GloveModelError(f"{path}: unknown glove model kind {meta.get('kind')!r}; known: {', '.join(_KINDS)}")
    try:
        model = cls(
            sensor_names=meta["sensor_names"],
            output_names=meta["output_names"],
            info=meta.get("info", {}),
            **meta.get("scalars", {}),
            **arrays,
        )
    except GloveModelError as exc:
        raise GloveModelError(f"{path}: {exc}") from None
    except (TypeError, KeyError) as exc:
        raise GloveModelError(f"{path}: incomplete glove model ({exc})") from None
    if n_sensors is not None and model.n_sensors != n_sensors:
        raise GloveModelError(f"{path}: the model is for {model.n_sensors} sensors, the glove has {n_sensors}")
    return model


_DEFAULT: dict[str, GloveModel] = {}


def _default_model(kind: str, normalised: bool = False) -> GloveModel:
    key = f"{kind}{'/normalised' if normalised else ''}"
    if key not in _DEFAULT:
        if normalised:
            path = NORMALISED_RIDGE_PATH if kind == "ridge" else NORMALISED_MODEL_PATH
        else:
            path = DEFAULT_RIDGE_PATH if kind == "ridge" else DEFAULT_MODEL_PATH
        if not path.is_file():
            raise GloveModelError(
                f"the shipped glove model {path} is missing; train one with `handfusion train-glove{'' if normalised else ' --raw'}`"
            )
        _DEFAULT[key] = load_glove_model(path)
    return _DEFAULT[key]


#: Output names of the reference glove's models: the articulation DOFs.
ARTICULATION_OUTPUTS = cv.ARTICULATION_NAMES
