"""What reads the glove in the tracker: the model it was given, and for a per-wear normalised model its
raw companion, calibrated on the camera's labels, where the normalisation cannot be trusted.

A per-wear normalised model reads a wear well once its normalisation is settled: measured from its
readings (its sensors covered enough of their range) or fitted to its labels
(:class:`~.glove_wear.LabelWearFit`).  Until then, and for the outputs it is measured to read worse
(:class:`GloveReaderChoice`), the shipped raw model reads the glove, as the calibrator learnt it on
the raw (drift-corrected) readings: a wear whose fingers barely move is then read as well as the raw
default reads it (``docs/fusion.md``, "The glove's wear").
"""

from __future__ import annotations

import dataclasses
from collections import deque

import numpy as np

from ..sensors.glove.calibrator import GloveCalibrator
from ..sensors.glove.drift import DriftSettings, DriftTracker
from ..sensors.glove.model import GloveEstimate, GloveModel, confidence_from_sigma
from .self_calibration import glove_calibration_settings


class GloveReaderChoice:
    """Which reader reads each output of a settled wear of a per-wear normalised glove: the normalised
    model as the label fit leaves it, or the raw companion as the calibrator learnt it.  At each
    calibration tick both are scored on the camera's new labels before either learns them
    (``score``); an output is read by the normalised model while its error over the last ``window``
    scored labels is no higher than the raw companion's (and until ``min_labels`` of it are scored).
    Some sensors of a wear are read better one way (those that cover enough of their range), some
    the other (a finger that barely moves: neither its readings nor its labels pin its
    normalisation down, and read through it the finger goes wrong where it moves later)."""

    def __init__(self, span_rad, window: int = 300, min_labels: int = 60, min_confidence: float = 0.5):
        self.span = np.asarray(span_rad, float)  # (D,) each output's range in training
        self.window, self.min_labels, self.min_confidence = window, min_labels, min_confidence
        self._scores = deque()  # per label: (D,) weighted squared errors normalised, raw companion, (D,) weights
        self._use = None  # normalised_outputs, until the scores change

    def score(self, normalised, raw, labels, confidence) -> None:
        """Angles ``(n, D)`` rad of the two readers at ``n`` new labels ``(n, D)`` with ``confidence (n, D)``."""
        y = np.asarray(labels, float)
        w = np.asarray(confidence, float)
        w = np.where((w >= self.min_confidence) & np.isfinite(y), w, 0.0)

        def err(pred):
            e = (np.asarray(pred, float) - y) / self.span
            return np.where(w > 0, w * np.nan_to_num(e * e, nan=0.0), 0.0)

        self._scores.extend(zip(err(normalised), err(raw), w))
        while len(self._scores) > self.window:
            self._scores.popleft()
        self._use = None

    @property
    def normalised_outputs(self) -> np.ndarray:
        """``(D,)`` bool: the outputs the normalised model reads at least as well (or not yet scored enough)."""
        if self._use is None:
            rows = np.array(self._scores).reshape(-1, 3, len(self.span))
            norm, raw = rows[:, 0].sum(axis=0), rows[:, 1].sum(axis=0)
            self._use = (np.count_nonzero(rows[:, 2] > 0, axis=0) < self.min_labels) | (norm <= raw)
        return self._use

    def merged(self, normalised: GloveEstimate, raw) -> GloveEstimate:
        """The two readers' estimates of the same frames, each output from the one that reads it (``raw()``
        gives the raw companion's :class:`GloveEstimate`, called only where one of its outputs is read)."""
        use = self.normalised_outputs
        if use.all():
            return normalised
        raw = raw()
        return GloveEstimate(
            np.where(use, normalised.angles, raw.angles),
            np.where(use, normalised.confidence, raw.confidence),
            np.where(use, normalised.sigma, raw.sigma),
            normalised.sensor_ok | raw.sensor_ok,
            tuple(sorted(set(normalised.bad_sensors) | set(raw.bad_sensors))),
            {**raw.faults, **normalised.faults},
        )

    def new_wear(self) -> None:
        """The glove was put on again: the scores of the old wear do not say how this one reads."""
        self._scores.clear()
        self._use = None


class GloveReaders:
    """The tracker's readers of the glove for ``glove_model`` (the model as given, ``model_in``, read in
    the reference wear's frame when normalised per wear), its ``glove_wear`` stage and
    :class:`~.options.TrackerOptions` ``options``; ``rate_hz`` the glove's.

    Attributes:
        fallback: the raw companion (:func:`raw_companion`) or None.
        calibrated_model: the model the calibrator learns: the raw companion where the label fit
            reads the normalised one, else ``glove_model``.
        calibration: the options the self-calibration runs with (the calibrator off where the label
            fit reads the model and there is no raw companion to learn instead).
        drift: the raw companion's :class:`~..sensors.glove.drift.DriftTracker`, or None.
        choice: the per-output :class:`GloveReaderChoice` where both read a settled wear, or None.
        unsettled_factor: where there is no raw companion, an unsettled wear's errors are counted this many
            times (``noise.unsettled_glove_factor``).
    """

    def __init__(self, glove_model: GloveModel, model_in: GloveModel, glove_wear, options, rate_hz: float):
        calibration = options.calibration
        self.fallback = raw_companion(model_in)
        self.calibrated_model, self.calibration = glove_model, calibration
        self.unsettled_factor = options.noise.unsettled_glove_factor
        self.drift = self.choice = self._settled = None
        if glove_wear is None or glove_wear.label_fit is None:
            return
        # On top of the wear's normalisation fitted to the labels, the calibrator only made the glove
        # worse: the normalised model is read as the label fit leaves it.
        self._settled = GloveCalibrator(glove_model, glove_calibration_settings("off", calibration.glove_refit_frames))
        if self.fallback is None or calibration.glove == "off":
            self.calibration = dataclasses.replace(calibration, glove="off")
            return
        self.calibrated_model = self.fallback
        if calibration.glove_drift:
            self.drift = DriftTracker(self.fallback, DriftSettings(rate_hz=rate_hz))
        self.choice = GloveReaderChoice(glove_model.output_range[:, 1] - glove_model.output_range[:, 0])

    @property
    def calibrates_fallback(self) -> bool:
        """Whether the calibrator learns the raw companion (on the drift-corrected raw readings)."""
        return self.choice is not None

    def push(self, raw) -> np.ndarray:
        """A raw sample ``(S,)`` pF as the raw companion's calibrator reads it (drift corrected)."""
        return self.drift.push(raw) if self.drift is not None else raw

    def restart_drift(self) -> None:
        """A new wear found with a sample: the raw companion's drift starts again."""
        if self.drift is not None:
            self.drift = DriftTracker(self.fallback, self.drift.settings)

    def new_wear(self) -> None:
        """A new wear, at the first tick after the sample it was found with: the choice starts again."""
        if self.choice is not None:
            self.choice.new_wear()

    def estimate(self, calibrator: GloveCalibrator, readings, settled: bool, raw, fallback_raw) -> GloveEstimate:
        """The glove at one sample: ``readings (S,)`` as ``glove_model`` reads them, whether the wear is
        ``settled``, the ``raw`` sample and ``fallback_raw`` (as :meth:`push` gave it)."""
        if not settled and self.fallback is not None:
            if self.calibrates_fallback:
                return calibrator.predict(fallback_raw[None])
            return self.fallback.predict(raw[None])
        glove = (calibrator if self._settled is None else self._settled).predict(readings[None])
        if not settled:  # another glove's normalised model, through the training wears' median normalisation
            sigma = glove.sigma * self.unsettled_factor
            return dataclasses.replace(glove, sigma=sigma, confidence=confidence_from_sigma(sigma))
        if self.choice is not None:
            glove = self.choice.merged(glove, lambda: calibrator.predict(fallback_raw[None]))
        return glove

    def score(self, calibrator: GloveCalibrator, readings, fallback_raw, labels, confidence) -> None:
        """Both readers scored on new labels ``(n, D)`` at the samples ``readings (n, S)`` (as ``glove_model``
        reads them) and ``fallback_raw (n, S)``, before either learns them."""
        if self.choice is not None and len(readings):
            ours = self._settled.predict(np.asarray(readings, float)).angles
            self.choice.score(ours, calibrator.predict(np.asarray(fallback_raw, float)).angles, labels, confidence)


def raw_companion(glove_model: GloveModel) -> GloveModel | None:
    """For a glove model on per-wear normalised readings, the shipped model on raw readings where it
    reads the same glove: what reads the glove until a wear's normalisation is known (it was trained
    across the wears' spread; the normalised model read through the training wears' median
    normalisation is worse there, ``docs/fusion.md``, "The glove's wear")."""
    if not glove_model.wear_normalised:
        return None
    raw = GloveModel.default()
    same = raw.sensor_names == glove_model.sensor_names and raw.output_names == glove_model.output_names
    return raw if same else None


__all__ = ["GloveReaderChoice", "GloveReaders", "raw_companion"]
