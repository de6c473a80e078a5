"""One wear of a per-wear normalised glove model calibrated from a labelled window: the wear's
normalisation from its readings, then fitted to the labels through the model's
:class:`~.normalisation.SensorResponse` (:func:`calibrate_wear`), guarded against labels that
disagree with the label-free model (:func:`label_agreement`).

Split from :mod:`.calibration` (which re-exports these names).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import CalibrationError
from .calibration_settings import CalibrationSettings
from .calibrator import GloveCalibrator
from .model import GloveModel
from .normalisation import WearNormalisation


@dataclass(frozen=True, eq=False)
class WearCalibration:
    """One wear calibrated by :func:`calibrate_wear`.

    Attributes:
        normalisation: the wear's :class:`~.normalisation.WearNormalisation` (from the readings alone).
        calibrator: the :class:`GloveCalibrator` of the model for this wear, after the labels.
        label_free: the model for this wear before any label (the normalised one, or the raw model
            when the window had too little motion to normalise on).
        disagreeing: names of the outputs whose labels were left out for disagreeing with the
            label-free model by more than :data:`MAX_LABEL_SHIFT` of their range.
    """

    normalisation: WearNormalisation
    calibrator: GloveCalibrator
    label_free: GloveModel
    disagreeing: tuple[str, ...] = ()


#: The most a wear's labels may move an output's mean from the label-free normalised model, as a
#: share of the output's range in training.  Normalised over 20 s, the smart-textile recordings'
#: label-free model is off by at most 0.13 of a range (a thumb channel), by 0.32 over 5 s: labels
#: asking for more carry a bias of their own (a camera's systematic error on one joint).
MAX_LABEL_SHIFT = 0.4


def label_agreement(model: GloveModel, readings, labels, confidence=None, max_shift: float = MAX_LABEL_SHIFT) -> np.ndarray:
    """``(D,)`` bool: the outputs whose labels ``(n, D)`` agree with ``model``'s estimate from
    ``readings (n, S)``, their confidence-weighted mean difference under ``max_shift`` times the
    output's range in training (:attr:`~.model.GloveModel.output_range`)."""
    y = np.asarray(labels, float)
    w = np.ones(y.shape) if confidence is None else np.asarray(confidence, float)
    w = np.where(np.isfinite(y) & np.isfinite(w), w, 0.0)
    diff = np.where(w > 0, y - model.predict(readings).angles, 0.0)
    shift = (w * diff).sum(axis=0) / np.maximum(w.sum(axis=0), 1e-12)
    span = model.output_range[:, 1] - model.output_range[:, 0]
    return np.abs(shift) <= max_shift * span


def calibrate_wear(
    base: GloveModel,
    readings,
    labels,
    confidence=None,
    settings: CalibrationSettings = CalibrationSettings(),
    raw: GloveModel | None = None,
    raw_settings: CalibrationSettings | None = None,
    previous: WearNormalisation | None = None,
    refine: bool = False,
) -> WearCalibration:
    """Calibrate a per-wear normalised ``base`` model for one wear from a window of it.

    First the wear's normalisation from ``readings (n, S)`` pF alone (``previous``, else the
    training wears' median, kept if the window has too little motion); the outputs whose labels
    ``(n, D)`` (``confidence (n, D)`` or None) disagree with that label-free model are left out
    (:func:`label_agreement`).  With the base model's :class:`~.normalisation.SensorResponse`, the
    normalisation is then fitted to the labels (:meth:`~.normalisation.WearNormalisation.from_labels`,
    the left-out outputs taken from the label-free model), which needs far less of the range of
    motion than the readings alone.  With ``refine``, and always where the normalisation could not
    be fitted to the labels, each sensor's gain and offset is then fitted through the model to the
    labels (:class:`GloveCalibrator`; on the smart-textile recordings refining helps neither after
    5 s nor after 40 s, see :mod:`handfusion.eval.glove_benchmark`).  With too little motion for
    either normalisation and a model on raw readings ``raw`` given, ``raw`` is calibrated instead
    (``raw_settings``).
    """
    if not base.wear_normalised:
        raise CalibrationError("calibrate_wear needs a model trained on per-wear normalised readings")
    population = base.population_normalisation()
    prior = population
    if previous is not None:  # a sensor faulty in the previous wear takes the population's figures
        known = previous.usable
        prior = WearNormalisation(
            np.where(known, previous.midrange_pf, population.midrange_pf),
            np.where(known, previous.range_pf, population.range_pf),
            previous.faults,
            previous.frames,
        )
    norm = WearNormalisation.from_readings(readings, expected_range_pf=population.range_pf, previous=prior)
    response = base.sensor_response()
    use_raw = norm.kept_previous and previous is None and raw is not None
    label_free = raw if use_raw else base.for_wear(norm)
    y = np.asarray(labels, float)
    conf = np.ones(y.shape) if confidence is None else np.array(confidence, float)
    agree = label_agreement(label_free, readings, y, conf) if len(y) else np.ones(base.n_outputs, bool)
    model, fitted_to_labels = label_free, False
    if response is not None and len(y):
        fitted, agree = _fit_to_labels(base, readings, y, conf, agree, label_free, response, prior, settings)
        if not fitted.kept_previous:
            norm, use_raw, fitted_to_labels = fitted, False, True
            model = base.for_wear(norm)
    conf[:, ~agree] = 0.0
    calibrator = GloveCalibrator(model, (raw_settings or settings) if use_raw else settings)
    if refine or not fitted_to_labels:
        calibrator.update(readings, y, conf, refit=False)
        calibrator.update(np.empty((0, model.n_sensors)), np.empty((0, model.n_outputs)), refit=True)
    return WearCalibration(norm, calibrator, label_free, tuple(np.asarray(model.output_names)[~agree]))


def fit_wear_to_labels(
    base: GloveModel,
    readings,
    labels,
    confidence,
    label_free: WearNormalisation,
    settings: CalibrationSettings = CalibrationSettings(),
    prior: WearNormalisation | None = None,
) -> tuple[WearNormalisation | None, np.ndarray]:
    """A wear's normalisation fitted to labels ``(n, D)`` (``confidence (n, D)``) at ``readings (n, S)``
    pF through ``base``'s sensor response, with the outputs whose labels disagree with the model
    under the readings-only normalisation ``label_free`` left out (:func:`label_agreement`, taken back
    where they help the others' fit).  ``prior``: where the fit starts from (default the training
    wears' median normalisation).  Returns the normalisation (None when the labels could not give
    one: too few, or too little motion) and ``(D,)`` bool, the outputs whose labels were used."""
    response = base.sensor_response()
    if response is None:
        raise CalibrationError("this glove model has no sensor response to fit a wear's normalisation to labels through")
    y = np.asarray(labels, float)
    conf = np.ones(y.shape) if confidence is None else np.asarray(confidence, float)
    model = base.for_wear(label_free)
    agree = label_agreement(model, readings, y, conf)
    prior = base.population_normalisation() if prior is None else prior
    fitted, agree = _fit_to_labels(base, readings, y, conf, agree, model, response, prior, settings)
    return (None if fitted.kept_previous else fitted), agree


#: Refits of the labelled normalisation with the left-out outputs taken from the fitted model.  After
#: 5 s of subject 3's left hand (smart-textile), one channel's labels biased by 0.6 of its range: RMSE
#: 0.028 / 0.035 / 0.010 (channels 9 / 15 / 0) with the label-free estimate in their place, 0.014 /
#: 0.016 / 0.009 after 2 refits, 0.0090 / 0.0088 / 0.0085 after 6 (clean labels 0.0085).
FILL_ROUNDS = 6


def _fit_to_labels(base, readings, y, conf, agree, label_free, response, prior, settings):
    """The normalisation fitted to the labels of the agreeing outputs (the others taken from the
    label-free model), and which outputs' labels it used.

    An output whose labels disagreed with the label-free model is taken back when its labels make
    the fitted model agree better with the *other* outputs' labels: over a short window the
    label-free model can be the one that is wrong, and a label with a bias of its own moves the
    offsets of the sensors it shares with other outputs away from their labels.
    """
    usable = (conf >= settings.min_confidence) & np.isfinite(y)
    estimate = label_free.predict(readings).angles

    def fit(outputs, estimate=estimate):
        trusted = usable & outputs
        return WearNormalisation.from_labels(readings, np.where(trusted, y, estimate), response, prior)

    def misfit(norm, outputs):
        """RMSE of the model for ``norm`` against the labels of ``outputs``, each output in its training range."""
        span = base.output_range[:, 1] - base.output_range[:, 0]
        err = np.where(usable & outputs, (base.for_wear(norm).predict(readings).angles - y) / span, 0.0)
        return float(np.sqrt(np.sum(err**2) / max(np.sum(usable & outputs), 1)))

    fitted = fit(agree)
    if fitted.kept_previous or agree.all():
        return fitted, agree
    agree = agree.copy()
    for j in np.flatnonzero(~agree):  # outputs, each a fit of a few hundred frames
        others = agree.copy()
        with_j = agree.copy()
        with_j[j] = True
        candidate = fit(with_j)
        if not candidate.kept_previous and misfit(candidate, others) < misfit(fitted, others):
            fitted, agree = candidate, with_j
    # The outputs still left out: the fitted model's estimate of them (from the glove, calibrated on
    # the other labels) is better than the label-free one; refitted on it a few times.
    for _ in range(FILL_ROUNDS if not agree.all() else 0):
        refitted = fit(agree, base.for_wear(fitted).predict(readings).angles)
        if refitted.kept_previous:
            break
        fitted = refitted
    return fitted, agree


__all__ = ["FILL_ROUNDS", "MAX_LABEL_SHIFT", "WearCalibration", "calibrate_wear", "fit_wear_to_labels", "label_agreement"]
