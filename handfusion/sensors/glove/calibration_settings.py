"""The settings of a :class:`~.calibration.GloveCalibrator` and the report of one of its updates.

Split from :mod:`.calibration` (which re-exports both) so that the calibrator's module holds the fits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CalibrationSettings:
    """How a :class:`GloveCalibrator` learns.  Frames are labelled frames (30 Hz from a depth camera).

    Attributes:
        min_confidence: labels with a lower confidence are ignored.
        outlier_k: a label further than ``outlier_k`` robust standard deviations from the current
            prediction, and at least ``min_outlier_rad``, is rejected; a frame with more than
            ``outlier_frame_share`` of its labels rejected is rejected whole.
        huber_k: residuals beyond ``huber_k`` robust standard deviations, and at least
            ``min_huber_rad``, are down-weighted (Huber).  The floors keep exact labels on hard
            poses from being taken for outliers when the residuals are mostly the model's own error.
        forgetting: weight factor per labelled frame of age (0.9996: half weight after about 1 min).
        buffer_frames, heldout_frames: the most recent frames kept for fitting and for the guard.
        block_frames: frames per block; every ``heldout_every``-th block is held out.
        refit_every: accepted frames between refits; ``min_frames`` / ``min_heldout`` before the first.
        affine_prior: prior precision of the input affine (gain 1, offset 0), in summed squared rad.
        spread_prior: the offsets' precision is ``affine_prior`` times ``(median sd / sd)^2`` per
            sensor, ``sd`` the model's :attr:`~.model.GloveModel.offset_sd` (how far the sensor's
            offset wandered between training wearings): a steady sensor is held closer to 0.
        head_prior: prior precision of the head around the base model's head, same units.
        refit_head: whether the head is refitted as a candidate besides the input affine alone.  Off
            by default: from a minute of labels the head learns that minute's poses and drift, and
            the held-out blocks, interleaved with the training ones, do not see it (measured in
            ``docs/fusion.md``; ``benchmarks/bench_glove_calibration.py``'s oracle keeps it on).
        curvature: whether the input transform also has a curvature per sensor (``+ c z^2``).
        gauss_newton_steps: Gauss-Newton iterations per refit (the Jacobian is taken anew only after
            a step that still lowered the objective by a tenth); ``max_fit_frames`` frames (the most
            recent, and a spread sample of the older) enter the affine fit.
        coverage_bins, coverage_min: an output's typical range is cut into ``coverage_bins`` bins;
            a bin is covered once ``coverage_min`` accepted labels fell in it.
        drift_share: the sensors' offsets are expected to drift after calibration by this share of
            their spread between wearings in training (sd); the predicted error grows accordingly.
    """

    min_confidence: float = 0.5
    outlier_k: float = 4.0
    outlier_frame_share: float = 0.3
    min_outlier_rad: float = float(np.radians(20.0))
    huber_k: float = 2.0
    min_huber_rad: float = float(np.radians(6.0))
    forgetting: float = 0.9996
    buffer_frames: int = 5400
    heldout_frames: int = 1800
    block_frames: int = 30
    heldout_every: int = 5
    refit_every: int = 90
    min_frames: int = 60
    min_heldout: int = 30
    affine_prior: float = 3.0
    head_prior: float = 300.0
    refit_head: bool = False
    curvature: bool = False
    gauss_newton_steps: int = 4
    max_fit_frames: int = 1500
    coverage_bins: int = 20
    coverage_min: int = 3
    drift_share: float = 0.3
    spread_prior: bool = True

    def __post_init__(self):
        if not 0.0 < self.forgetting <= 1.0:
            raise ValueError(f"forgetting must lie in (0, 1], got {self.forgetting}")
        for name in (
            "buffer_frames",
            "heldout_frames",
            "block_frames",
            "heldout_every",
            "refit_every",
            "min_frames",
            "min_heldout",
            "gauss_newton_steps",
            "max_fit_frames",
            "coverage_bins",
            "coverage_min",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)}")
        for name in ("outlier_k", "huber_k", "affine_prior", "head_prior"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")


@dataclass(frozen=True, eq=False)
class CalibrationReport:
    """What one :meth:`GloveCalibrator.update` did.

    Attributes:
        frames: frames given; ``accepted`` of them used (``heldout`` of those held out),
            ``low_confidence`` ignored for their confidence, ``outliers`` rejected as outliers.
        train_frames, heldout_frames: frames in the buffers after the update.
        refitted: whether a refit was tried; ``adopted`` the candidate taken (``"affine"``,
            ``"affine+head"``) or None if the mapping was kept.
        heldout_error: rad, robust mean absolute error on the held-out buffer of the mapping in
            use after the update (NaN while the buffer is empty); ``heldout_error_before`` before it.
        candidate_errors: ``{candidate: held-out error}`` of the refit's candidates.
        coverage: ``(D,)`` in [0, 1], the share of each output's typical range seen in accepted labels.
        bad_sensors: sensors flagged in the given readings.
    """

    frames: int
    accepted: int
    heldout: int
    low_confidence: int
    outliers: int
    train_frames: int
    heldout_frames: int
    refitted: bool
    adopted: str | None
    heldout_error: float
    heldout_error_before: float
    candidate_errors: dict
    coverage: np.ndarray
    bad_sensors: tuple[str, ...] = ()

    def format(self, output_names=None) -> str:
        """One paragraph for people."""
        names = output_names or [f"y{i}" for i in range(len(self.coverage))]
        low = [f"{n} {c:.0%}" for n, c in zip(names, self.coverage) if c < 0.5]
        err = f"{math.degrees(self.heldout_error):.2f} deg" if math.isfinite(self.heldout_error) else "n/a"
        text = (
            f"{self.accepted}/{self.frames} frames accepted ({self.low_confidence} low confidence, {self.outliers} outliers); "
            f"buffers {self.train_frames} + {self.heldout_frames} held out; held-out error {err}; "
            f"{'adopted ' + self.adopted if self.adopted else 'mapping kept' if self.refitted else 'no refit'}"
        )
        if low:
            text += f"; under half the range seen: {', '.join(low)}"
        if self.bad_sensors:
            text += f"; bad sensors: {', '.join(self.bad_sensors)}"
        return text


__all__ = ["CalibrationReport", "CalibrationSettings"]
