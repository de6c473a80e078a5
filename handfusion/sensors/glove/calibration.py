"""Self-calibration of a glove model, for this user and this wearing: the names of
:mod:`.calibrator` (:class:`GloveCalibrator`, the online fit to depth-camera labels),
:mod:`.calibration_settings` (its settings and reports) and :mod:`.wear_calibration`
(:func:`calibrate_wear`, a per-wear normalised model's wear from a labelled window) in one place.
"""

from __future__ import annotations

from .calibration_settings import CalibrationReport, CalibrationSettings
from .calibrator import (
    CALIBRATION_FORMAT,
    CalibrationError,
    GloveCalibrator,
    GloveModelError,
    Refit,
    model_fingerprint,
    run_refit,
)
from .wear_calibration import MAX_LABEL_SHIFT, WearCalibration, calibrate_wear, label_agreement

__all__ = [
    "CALIBRATION_FORMAT",
    "CalibrationError",
    "CalibrationReport",
    "CalibrationSettings",
    "GloveCalibrator",
    "GloveModelError",
    "MAX_LABEL_SHIFT",
    "Refit",
    "WearCalibration",
    "calibrate_wear",
    "label_agreement",
    "model_fingerprint",
    "run_refit",
]
