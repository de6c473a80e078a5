"""The self-calibration stage: confident depth frames become labels, and every calibration tick they refine
the glove mapping, the user's hand shape and (at growing intervals) the IMU arm chain.

The two heavy fits (the glove mapping's refit, the arm chain) run in a worker process (:mod:`.background`)
from that tick's data and take effect :data:`FIT_LAG_TICKS` calibration ticks later: ticks meanwhile do not
wait for them, and the poses do not depend on where or how fast they ran.
"""

from __future__ import annotations

import math

import numpy as np

from .. import conventions as cv
from ..calibration.hand_shape import HandShapeEstimator
from ..hand.model import HandModel
from ..sensors.glove.calibration import CalibrationSettings, GloveCalibrator, run_refit
from ..sensors.imu.calibration import ArmCalibration, CalibrationError, DepthLabels, calibrate_arm
from . import background
from .depth_observations import DepthObservation, glove_labels
from .imu_chain import FrozenOrientations, ImuChain
from .issues import IssueLog
from .poses import CalibrationState

#: Calibration ticks between starting a fit in the worker process and using it: reprocessing the
#: tracker benchmark's session on a 2-core machine (60 s in 8.4 s), the ticks waited 1.2 s for fits
#: with a lag of 2, 0.3 s with 4, none with 6.
FIT_LAG_TICKS = 6
#: Usable depth labels the arm calibration needs (:func:`~handfusion.sensors.imu.calibrate_arm`'s ``min_frames``).
ARM_MIN_LABELS = 90
#: IMU history kept beyond the label window (s).
_HISTORY_MARGIN_S = 10.0
#: What the worker process imports before its first fit (the fits' functions and their arguments' classes).
FIT_MODULES = (run_refit.__module__, calibrate_arm.__module__, FrozenOrientations.__module__)


def next_arm_refit_s(interval_s: float, arm: ArmCalibration, options) -> float:
    """s until the arm chain's next refit, the last one ``interval_s`` before and ``arm`` just put in use
    (``options``: :class:`~.options.CalibrationOptions`): doubled, up to ``imu_refit_max_s`` (a still
    shoulder's arm is known after the first fits) or, where ``arm`` moves the shoulder with the posture,
    up to ``imu_refit_trunk_s`` (a swaying trunk's posture model gains from every new label)."""
    cap = options.imu_refit_trunk_s if arm.moves_shoulder else options.imu_refit_max_s
    return min(2.0 * interval_s, cap)


def glove_calibration_settings(mode: str, refit_frames: int) -> CalibrationSettings:
    """The glove calibrator's settings for a tracker calibrating the glove ``"full"`` or ``"affine"``."""
    if mode == "full":
        return CalibrationSettings(refit_every=refit_frames, refit_head=True)
    # Only the depth network's surest phalanges (confidence >= 0.9) teach the per-sensor affine: on the
    # benchmark's first two users this takes the glove from 0.054 / 0.109 rad to 0.053 / 0.085 rad,
    # where labels from 0.5 up made the first worse (0.062).
    return CalibrationSettings(refit_every=refit_frames, refit_head=False, affine_prior=100.0, min_confidence=0.9)


class SelfCalibration:
    """Labels gathered from consistent, confident depth frames, and the fits they feed.

    ``options``: the tracker's :class:`~.options.CalibrationOptions`; ``imu``: its
    :class:`~.options.ImuOptions`; ``glove_model``: the glove model in use (in the reference wear's frame
    for a wear-normalised one); ``template``: the hand the shape estimate starts from; ``chain``: the IMU
    chain whose arm calibration is refitted."""

    def __init__(self, options, imu, glove_model, template: HandModel, chain: ImuChain, issues: IssueLog):
        self.options, self.imu_options, self.chain, self.issues = options, imu, chain, issues
        self.glove_model = glove_model
        self.calibrator = GloveCalibrator(glove_model, glove_calibration_settings(options.glove, options.glove_refit_frames))
        self.shape = HandShapeEstimator(template)
        self.template = template
        self.model = template  # the user's hand as calibrated so far
        self.base_joints = np.asarray(template.rest_joints[cv.PALM_JOINTS[1:]], float)  # (5, 3) mm in the hand frame
        self._pending = []  # (DepthObservation, glove readings or None) waiting for the next calibration
        self._labels = {"t": [], "rot": [], "wrist": [], "conf": []}  # the arm fit's, over the label window
        self.count = 0  # calibration ticks so far
        self.last_t = -math.inf  # s, the last calibration tick
        self._glove_refit: tuple[int, background.Fit] | None = None  # (tick to use it at, fit returning a glove Refit)
        self._arm_fit: tuple[int, background.Fit] | None = None  # (tick to use it at, fit returning an ArmCalibration)
        self._last_imu_fit = -math.inf
        self._fit_started_t = -math.inf
        self._imu_interval = options.imu_refit_s
        if options.background:
            background.prestart(FIT_MODULES)  # ready by the first fit, seconds of session later

    def due(self, t: float) -> bool:
        """Whether the tick at ``t`` s is a calibration tick."""
        return t - self.last_t >= self.options.interval_s

    def add_label(self, obs: DepthObservation, readings: np.ndarray | None) -> None:
        """A consistent, confident depth frame (and the glove readings at its time) for the next calibration."""
        self._pending.append((obs, readings))

    def new_glove_wear(self) -> None:
        """The glove was put on again: the calibrator drops the old wear's labels (keeping its mapping)
        and a glove refit still running on them is not used."""
        self.calibrator.new_wear()
        self._glove_refit = None

    def run(self, t: float) -> bool:
        """The calibration tick at ``t`` s; whether the hand shape changed (poses derived under the one
        before are to be derived again)."""
        cfg = self.options
        self.last_t = t
        self.count += 1
        self._adopt_background_fits()
        self.chain.measure_wrist_drift(t, cfg.interval_s)
        pending, self._pending = self._pending, []
        with_glove = [p for p in pending if p[1] is not None and len(p[1]) == self.glove_model.n_sensors]
        if cfg.glove == "off":
            with_glove = []
        if with_glove:
            labels, conf = glove_labels([p[0] for p in with_glove], self.model)
            later = cfg.background
            report = self.calibrator.update(np.array([p[1] for p in with_glove]), labels, conf, refit=False if later else None)
            for name in report.bad_sensors:
                self.issues.note(f"glove sensor {name}: faulty reading seen while calibrating; its DOFs are less confident")
            if later and self.calibrator.refit_due and self._glove_refit is None:
                self._glove_refit = (self.count + FIT_LAG_TICKS, background.start(run_refit, self.calibrator.refit_later()))
        if pending:
            estimate = self.shape.update(
                np.array([p[0].pose.joints for p in pending]), np.array([p[0].pose.confidence for p in pending])
            )
            self.model = estimate.to_model(self.template)
            if estimate.base_joints is not None:
                self.base_joints = np.asarray(estimate.base_joints, float)
            lab = self._labels
            for obs, _ in pending:
                lab["t"].append(obs.time_s)
                lab["rot"].append(obs.rotation)
                lab["wrist"].append(obs.wrist_mm)
                lab["conf"].append(obs.palm_confidence)
            start = np.searchsorted(lab["t"], t - cfg.imu_label_window_s)
            for key in lab:
                del lab[key][:start]
        chain = self.chain
        if (
            chain.ready(t)
            and t - self._last_imu_fit >= self._imu_interval
            and len(self._labels["t"]) >= ARM_MIN_LABELS
            and self._arm_fit is None
        ):
            lab = self._labels
            pick = np.unique(np.linspace(0, len(lab["t"]) - 1, min(len(lab["t"]), cfg.imu_max_labels)).astype(int))
            labels = DepthLabels(*(np.array(lab[k])[pick] for k in ("t", "rot", "wrist", "conf")))
            # As the fit counts them: confident labels with a working hand IMU (none in its start-up
            # window).  With fewer, the fit would only be postponed, and known so a lag later.
            usable = int(np.count_nonzero(chain.held["hand"].at(labels.confident().timestamps)[1] > 0))
            if usable >= ARM_MIN_LABELS:
                self._start_arm_fit(t, labels)
        chain.forget_before(t - cfg.imu_label_window_s - self.imu_options.anchor_s - _HISTORY_MARGIN_S)
        return bool(pending)

    def _start_arm_fit(self, t: float, labels: DepthLabels) -> None:
        self._last_imu_fit = self._fit_started_t = t
        chain = self.chain
        if self.options.background:
            # The filters go on taking samples meanwhile: the fit gets their orientations at the labels now.
            held = {seg: FrozenOrientations(h, labels.timestamps) for seg, h in chain.held.items()}
            args = (held, labels, dict(chain.nominal_mountings), chain.prior, self.model, ARM_MIN_LABELS)
            self._arm_fit = (self.count + FIT_LAG_TICKS, background.start(calibrate_arm, *args))
        else:
            self._use_arm_fit(
                lambda: calibrate_arm(chain.held, labels, chain.nominal_mountings, chain.prior, self.model, ARM_MIN_LABELS)
            )

    def _adopt_background_fits(self) -> None:
        """Put the fits started ``FIT_LAG_TICKS`` calibration ticks ago in use (waiting for them if still running)."""
        if self._glove_refit is not None and self._glove_refit[0] <= self.count:
            job, self._glove_refit = self._glove_refit[1], None
            try:
                self.calibrator.adopt(job.result())
            except Exception as exc:  # noqa: BLE001 - a failed refit leaves the mapping in use; the tracker goes on
                self.issues.note(f"glove refit failed ({type(exc).__name__}: {exc}); the mapping in use stays", "glove refit")
        if self._arm_fit is not None and self._arm_fit[0] <= self.count:
            job, self._arm_fit = self._arm_fit[1], None
            self._use_arm_fit(job.result)

    def _use_arm_fit(self, fit) -> None:
        """Put the :class:`ArmCalibration` that ``fit()`` returns in use; one that fails is noted, and tried again later."""
        try:
            arm = fit()
        except CalibrationError as exc:
            self.issues.note(f"IMU arm calibration postponed: {exc}", "imu calibration")
            return
        except Exception as exc:  # noqa: BLE001 - a fit that broke leaves the calibration in use; the tracker goes on
            self.issues.note(f"IMU arm calibration failed ({type(exc).__name__}: {exc}); tried again later", "imu calibration")
            return
        self.chain.adopt_arm(arm, self._fit_started_t)
        self._imu_interval = next_arm_refit_s(self._imu_interval, arm, self.options)  # only a fit that worked waits longer

    def state(self) -> CalibrationState:
        """What self-calibration has learnt so far."""
        return CalibrationState(
            np.array(self.model.phalange_lengths),
            np.array(self.base_joints),
            int(self.calibrator.adopted),
            np.array(self.calibrator.coverage(), float),
            self.chain.arm,
        )
