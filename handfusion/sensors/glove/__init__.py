"""The glove estimator: stretch-sensor readings to the 20 articulation DOFs, calibrated by the camera.

* :mod:`.model`: :class:`GloveModel` (:class:`RidgeGloveModel`, :class:`LayoutGloveModel`), readings
  ``(n, S)`` pF to angles ``(n, D)`` rad with a confidence per angle; the shipped models are
  :meth:`GloveModel.default` (raw readings) and ``GloveModel.default(normalised=True)`` (per-wear
  normalised readings, read through :meth:`GloveModel.for_wear`).
* :mod:`.normalisation`: :class:`WearNormalisation`, each sensor's offset and scale for this wear
  from the readings alone (models trained on normalised readings serve any wear);
  :mod:`.wear_normaliser` follows it while streaming.
* :mod:`.calibration`: :class:`GloveCalibrator`, online self-calibration for one user and wearing;
  :func:`calibrate_wear`, a wear normalised and then calibrated from a labelled window.
* :mod:`.drift`: :class:`DriftTracker`, the sensors' drift followed without labels (the floor of
  each sensor's readings), so that a calibration stays right while the camera cannot see the hand.
* :mod:`.train`, :mod:`.data`, :mod:`.evaluation`: training and evaluation on simulated users.
* :mod:`.cli`: the ``train-glove`` and ``evaluate-glove`` commands.
"""

from .calibration import (
    CalibrationError,
    CalibrationReport,
    CalibrationSettings,
    GloveCalibrator,
    WearCalibration,
    calibrate_wear,
)
from .drift import DriftSettings, DriftTracker
from .model import (
    CONFIDENCE_SCALE_RAD,
    GloveEstimate,
    GloveModel,
    GloveModelError,
    LayoutGloveModel,
    RidgeGloveModel,
    SensorCheck,
    confidence_from_sigma,
    load_glove_model,
)
from .normalisation import NormalisationSettings, WearNormalisation

__all__ = [
    "CONFIDENCE_SCALE_RAD",
    "CalibrationError",
    "CalibrationReport",
    "CalibrationSettings",
    "DriftSettings",
    "DriftTracker",
    "GloveCalibrator",
    "GloveEstimate",
    "GloveModel",
    "GloveModelError",
    "LayoutGloveModel",
    "NormalisationSettings",
    "RidgeGloveModel",
    "SensorCheck",
    "WearCalibration",
    "WearNormalisation",
    "calibrate_wear",
    "confidence_from_sigma",
    "load_glove_model",
]
