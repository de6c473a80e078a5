"""The glove's wears in the tracker: a re-donning found from the readings alone, and a wear's
normalisation fitted to the camera's confident labels.

**Re-donning** (:class:`RedonDetector`).  The glove's sensors are read through a few joints each, so
over a wear every sensor is well predicted from the others (a ridge regression on the wear's
standardised readings).  Putting the glove on again moves each sensor's gain and offset on its own:
the others then predict it badly, whatever the hand does.  Every ``check_s`` the median over the
usable sensors of ``|median residual over the last check_s| / residual sd`` is taken; above
``threshold`` at ``confirm`` checks in a row it is a new wear, begun at the first of them (a pose
the fit window did not hold raises one check, not several).  The cross-sensor model is refitted every ``refit_s`` on the wear's
trailing ``fit_s`` (slow drift and the wear's warm-up are followed), and a new wear waits for
``min_fit_s`` of its own readings before it can be left.  A stuck or disconnected sensor (no spread
in the fit window) and missing readings take no part.

**Label fit** (:class:`LabelWearFit`, for a model on per-wear normalised readings that carries the
training wears' :class:`~handfusion.sensors.glove.normalisation.SensorResponse`): the wear's raw
readings at the camera's confident labels are kept; once there are enough, the wear's
normalisation is fitted to them (:func:`~handfusion.sensors.glove.wear_calibration.fit_wear_to_labels`:
``WearNormalisation.from_labels``, with the outputs whose labels disagree with the label-free model
left out) and used only where it beats the readings-only normalisation on held-out labels and
agrees with it on every output's mean within
:data:`~handfusion.sensors.glove.wear_calibration.MAX_LABEL_SHIFT` of the output's range.  Models
on raw readings (the shipped ones) have no sensor response: there the calibrator alone learns the
new wear, from its own labels only (its buffers are emptied at a re-donning, its mapping kept as
where the new wear starts).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from .. import conventions as cv
from ..hand.angles import angles_from_joints
from ..sensors.glove.normalisation import WearNormalisation
from ..sensors.glove.wear_calibration import fit_wear_to_labels, label_agreement

#: s of raw glove readings kept for the label fit (a label looks up the reading at its time).
_RAW_KEEP_S = 1.0


@dataclass(frozen=True)
class RedonSettings:
    """How :class:`RedonDetector` tells a re-donning.

    Attributes:
        rate_hz: the glove's frame rate, Hz.
        fit_s: the trailing window of the wear the cross-sensor model is fitted on, s.
        min_fit_s: a wear's first model waits for this much of it, s.
        refit_s: the model is refitted this often, s.
        check_s: the median residual of the last ``check_s`` is checked this often, s.
        threshold, confirm: a new wear when the median over sensors of ``|median residual| /
            residual sd`` exceeds ``threshold`` at ``confirm`` checks in a row (``docs/fusion.md``
            has the figures it was chosen on).
        ridge: the cross-sensor regression's ridge, on standardised readings.
        min_sensors: fewer usable sensors than this cannot tell a re-donning.
    """

    rate_hz: float = 60.0
    fit_s: float = 40.0
    min_fit_s: float = 30.0
    refit_s: float = 5.0
    check_s: float = 1.0
    threshold: float = 8.0
    confirm: int = 2
    ridge: float = 1e-3
    min_sensors: int = 6

    def __post_init__(self):
        if not (self.rate_hz > 0 and self.check_s > 0 and self.refit_s >= self.check_s):
            raise ValueError(f"RedonSettings need a positive rate and check_s <= refit_s, got {self}")
        if not (0 < self.min_fit_s <= self.fit_s and self.threshold > 0 and self.ridge > 0):
            raise ValueError(f"RedonSettings need 0 < min_fit_s <= fit_s, a positive threshold and ridge, got {self}")

    def frames(self, seconds: float) -> int:
        return max(int(round(seconds * self.rate_hz)), 1)


class RedonDetector:
    """Re-donnings of the glove told from its readings alone: ``push(readings (n, S) pF)`` returns
    the frame indices (counted from the first pushed) at which a new wear was found.

    :attr:`wear` counts the wears (0 the first), :attr:`statistic` is the last check's value.
    Chunk-invariant: the same readings give the same results however they are split into pushes.
    """

    def __init__(self, n_sensors: int, settings: RedonSettings = RedonSettings()):
        self.settings = settings
        self.wear = 0
        self.statistic = float("nan")
        self._ring = np.full((settings.frames(settings.fit_s), int(n_sensors)), np.nan)
        self._frames = 0
        self._wear_start = 0
        self._model = None  # (mean (S,), sd (S,), use (S,), precision / diag (S, S), residual sd (S,))
        self._above = 0  # checks in a row above the threshold

    @property
    def n_sensors(self) -> int:
        return self._ring.shape[1]

    @property
    def wear_frames(self) -> int:
        """Frames pushed since the wear in progress began (by the detector's reckoning)."""
        return self._frames - self._wear_start

    def push(self, readings) -> list[int]:
        x = np.atleast_2d(np.asarray(readings, float))
        if x.ndim != 2 or x.shape[1] != self.n_sensors:
            raise ValueError(f"glove readings must be (n, {self.n_sensors}) pF, got shape {np.shape(readings)}")
        cfg = self.settings
        check, found, start = cfg.frames(cfg.check_s), [], 0
        while start < len(x):  # runs between checks: one a check's readings, not per frame
            k = self._frames
            if k % check == 0 and k > 0 and self._check(k):
                found.append(self._wear_start)
            stop = min(len(x), start + check - k % check)
            self._ring[np.arange(k, k + stop - start) % len(self._ring)] = x[start:stop]
            self._frames += stop - start
            start = stop
        return found

    def start_wear(self) -> None:
        """A re-donning told otherwise (the wear normaliser's jump test): a new wear from the next
        frame on, whose cross-sensor model waits for ``min_fit_s`` of it."""
        self.wear += 1
        self._wear_start, self._model, self._above = self._frames, None, 0

    def _rows(self, n: int) -> np.ndarray:
        n = min(n, len(self._ring), self._frames - self._wear_start)
        return self._ring[np.arange(self._frames - n, self._frames) % len(self._ring)]

    def _check(self, k: int) -> bool:
        """At frame ``k`` (a check boundary): whether the last check's readings began a new wear."""
        cfg = self.settings
        check = cfg.frames(cfg.check_s)
        if self._model is not None:
            self.statistic = self._statistic(self._rows(check))
            self._above = self._above + 1 if self.statistic > cfg.threshold else 0
            if self._above >= cfg.confirm:
                self.wear += 1
                self._wear_start, self._model, self._above = k - cfg.confirm * check, None, 0
                return True
        seen = k - self._wear_start
        # (not refitted while a check is above the threshold: the fit would take the new wear in)
        if seen >= cfg.frames(cfg.min_fit_s) and not self._above and (self._model is None or k % cfg.frames(cfg.refit_s) < check):
            self._model = self._fit(self._rows(cfg.frames(cfg.fit_s)))
        return False

    def _fit(self, x: np.ndarray):
        """The cross-sensor model of the window ``x (n, S)``, or None where too few sensors move."""
        finite = np.isfinite(x)
        seen = finite.mean(axis=0) >= 0.9  # a sensor missing more often takes no part
        rows = x[finite[:, seen].all(axis=1)]
        mean, sd = np.zeros(self.n_sensors), np.zeros(self.n_sensors)
        if len(rows):
            mean[seen], sd[seen] = rows[:, seen].mean(axis=0), rows[:, seen].std(axis=0)
        use = seen & (sd > 1e-9)  # (stuck or disconnected: no spread)
        if use.sum() < self.settings.min_sensors or len(rows) < 2 * use.sum():
            return None
        z = (rows[:, use] - mean[use]) / sd[use]
        precision = np.linalg.inv(z.T @ z / len(z) + self.settings.ridge * np.eye(use.sum()))
        weight = precision / np.diag(precision)  # residual of sensor i given the others: (z @ weight)_i
        resid_sd = np.std(z @ weight, axis=0)
        return mean, sd, use, weight, np.maximum(resid_sd, 1e-6)

    def _statistic(self, x: np.ndarray) -> float:
        mean, sd, use, weight, resid_sd = self._model
        z = (x[:, use] - mean[use]) / sd[use]
        z = z[np.all(np.isfinite(z), axis=1)]
        if len(z) < max(len(x) // 2, 1):
            return float("nan")  # mostly missing: no verdict
        return float(np.median(np.abs(np.median(z @ weight, axis=0)) / resid_sd))


@dataclass(frozen=True)
class LabelFitSettings:
    """When :class:`LabelWearFit` fits a wear's normalisation to the camera's labels.

    Attributes:
        min_labels: labelled frames of the wear before the first fit (30 Hz: 5 s).
        every: labelled frames between fits; ``max_labels`` the most kept (the wear's latest).
        heldout_every: every this-th block of ``block`` labelled frames is held out of the fit, to
            judge it against the readings-only normalisation.
        min_gain: the fit is used only when its held-out error is below ``1 - min_gain`` times
            the readings-only one's.
    """

    min_labels: int = 150
    every: int = 150
    max_labels: int = 1800
    heldout_every: int = 5
    block: int = 30
    min_gain: float = 0.05


class LabelWearFit:
    """One wear's normalisation fitted to the camera's labels, for a per-wear normalised ``base``
    model with a sensor response.  ``add(readings (n, S) pF raw, labels (n, D), confidence (n, D))``;
    ``fit(label_free)`` (the readings-only normalisation in use) returns the normalisation to use
    (``label_free`` where the labels do not beat it) and a note for people, or None when not due."""

    def __init__(self, base, settings: LabelFitSettings = LabelFitSettings()):
        self.base, self.settings = base, settings
        self.response = base.sensor_response()
        self.fitted: WearNormalisation | None = None  # the wear's labelled normalisation in use
        self.prior = base.population_normalisation()  # where a wear's fit starts from
        self._free_at_fit = None  # the readings-only midrange when the fit was made (pF)
        self._x, self._y, self._c = [], [], []
        self._since = 0

    def new_wear(self) -> None:
        """The glove was put on again: the labels are dropped; the last wear's fit is the next one's prior."""
        if self.fitted is not None:
            population = self.base.population_normalisation()
            known = self.fitted.usable
            self.prior = WearNormalisation(
                np.where(known, self.fitted.midrange_pf, population.midrange_pf),
                np.where(known, self.fitted.range_pf, population.range_pf),
            )
        self.fitted, self._free_at_fit = None, None
        self._x, self._y, self._c, self._since = [], [], [], 0

    def in_use(self, label_free: WearNormalisation) -> WearNormalisation:
        """The normalisation the model reads through now: the labelled fit moved by the readings-only
        normalisation's drift since it was made, else ``label_free``."""
        if self.fitted is None:
            return label_free
        drift = np.nan_to_num(label_free.midrange_pf - self._free_at_fit)
        return WearNormalisation(self.fitted.midrange_pf + drift, self.fitted.range_pf, self.fitted.faults, self.fitted.frames)

    def rebase(self, label_free: WearNormalisation) -> None:
        """The readings-only normalisation was measured on this wear for the first time: its step from
        the one before is the wear the labelled fit has learnt already, not drift to follow."""
        if self.fitted is not None:
            self._free_at_fit = np.array(label_free.midrange_pf)

    def add(self, readings, labels, confidence) -> None:
        self._x.extend(np.atleast_2d(readings))
        self._y.extend(np.atleast_2d(labels))
        self._c.extend(np.atleast_2d(confidence))
        self._since += len(np.atleast_2d(readings))
        cut = len(self._x) - self.settings.max_labels
        if cut > 0:
            del self._x[:cut], self._y[:cut], self._c[:cut]

    def due(self) -> bool:
        cfg = self.settings
        return self.response is not None and len(self._x) >= cfg.min_labels and self._since >= cfg.every

    def fit(self, label_free: WearNormalisation, settings) -> tuple[WearNormalisation | None, str]:
        """The normalisation to use and a note (``""`` when nothing changed); ``settings``: the
        calibrator's :class:`~handfusion.sensors.glove.calibration.CalibrationSettings`."""
        self._since = 0
        cfg = self.settings
        x, y, c = np.array(self._x), np.array(self._y), np.array(self._c)
        held = (np.arange(len(x)) // cfg.block) % cfg.heldout_every == cfg.heldout_every - 1
        fitted, agree = fit_wear_to_labels(self.base, x[~held], y[~held], c[~held], label_free, settings, self.prior)
        if fitted is None:
            return None, ""
        usable = (c[held] >= settings.min_confidence) & np.isfinite(y[held]) & agree
        span = self.base.output_range[:, 1] - self.base.output_range[:, 0]

        def error(norm):
            est = self.base.for_wear(norm).predict(x[held]).angles
            return float(np.sqrt(np.sum(np.where(usable, (est - y[held]) / span, 0.0) ** 2) / max(usable.sum(), 1)))

        if not usable.any():
            return None, ""
        # Against the glove's own normalisation, not only the labels: the fitted model must agree
        # with the readings-only one on every output's mean (a bias all labels share passes the
        # held-out check).
        consistent = label_agreement(self.base.for_wear(label_free), x, self.base.for_wear(fitted).predict(x).angles).all()
        e_fit, e_free = error(fitted), error(label_free)
        take = consistent and e_fit < (1.0 - cfg.min_gain) * e_free
        was = self.fitted is not None
        self.fitted = fitted if take else None
        self._free_at_fit = np.array(label_free.midrange_pf) if take else None
        if take == was:
            return (fitted if take else None), ""
        verb = "fitted to the camera's labels" if take else "back to the readings alone"
        left = [str(n) for n, a in zip(self.base.output_names, agree) if not a]
        note = f"glove wear normalisation {verb} (held-out error {e_fit:.3f} against {e_free:.3f} of a range)"
        return (fitted if take else None), note + (f"; labels left out: {', '.join(left)}" if left else "")


class GloveWearStage:
    """The tracker's glove wears: ``push(t, raw readings (S,))`` gives the time a new wear began
    where :class:`RedonDetector` found one (``restart_detector`` where one was found otherwise),
    ``new_wear`` starts the label fit again; with a :class:`LabelWearFit`, ``add_label`` and
    ``calibrate`` fit the wear's normalisation to the camera's labels and ``normalisation`` gives
    the one to read through.

    Made by :meth:`for_tracker` (None where neither part is on or possible)."""

    def __init__(self, detector: RedonDetector | None, label_fit: LabelWearFit | None):
        self.detector, self.label_fit = detector, label_fit
        self.notes: list[str] = []  # the label fit's
        self._raw = deque()  # (t, raw readings) of the last second, for the label fit
        self._pending = []  # (DepthObservation, raw readings) since the last calibration tick

    @classmethod
    def for_tracker(cls, model, options, rate_hz: float) -> GloveWearStage | None:
        """For the glove ``model`` as given to the tracker and its
        :class:`~.options.CalibrationOptions`: the detector with ``glove_redon``, the label fit with
        ``glove_label_wear`` where the model reads per-wear normalised readings and has a sensor response."""
        detector = RedonDetector(model.n_sensors, RedonSettings(rate_hz=rate_hz)) if options.glove_redon else None
        fit = options.glove_label_wear and model.wear_normalised and model.sensor_response() is not None
        label_fit = LabelWearFit(model) if fit else None
        return None if detector is None and label_fit is None else cls(detector, label_fit)

    def push(self, t: float, readings) -> float | None:
        """A glove sample at ``t`` s (raw pF, ``(S,)``): the time the new wear began (s) where the
        detector found one with it, else None."""
        if self.label_fit is not None:
            self._raw.append((t, np.asarray(readings, float)))
            while self._raw and self._raw[0][0] < t - _RAW_KEEP_S:
                self._raw.popleft()
        if self.detector is None or not self.detector.push(readings):
            return None
        return t - self.detector.wear_frames / self.detector.settings.rate_hz

    def restart_detector(self) -> None:
        """A new wear found otherwise: the detector starts on it."""
        if self.detector is not None:
            self.detector.start_wear()

    def new_wear(self, began: float) -> None:
        """A new wear begun at ``began`` s: the label fit starts again (its labels since then kept)."""
        if self.label_fit is not None:
            self.label_fit.new_wear()
            self._pending = [p for p in self._pending if p[0].time_s >= began]

    def add_label(self, obs, t_reading: float | None) -> None:
        """A label (a confident depth observation) for the label fit, with the raw reading at ``t_reading``."""
        if self.label_fit is None or t_reading is None:
            return
        for tg, r in reversed(self._raw):
            if tg <= t_reading:
                self._pending.append((obs, r))
                return

    def calibrate(self, hand_model, label_free: WearNormalisation, settings) -> None:
        """A calibration tick: the pending labels (angles under ``hand_model``) join the wear's, and the
        label fit is made when due (against ``label_free``, the readings-only normalisation in use)."""
        pending, self._pending = self._pending, []
        fit = self.label_fit
        if fit is None:
            return
        if pending:
            joints = np.array([p[0].pose.joints for p in pending])
            labels = angles_from_joints(joints, "fixed", hand_model)[:, cv.ARTICULATION]
            conf = np.array([p[0].dof_confidence for p in pending])[:, cv.ARTICULATION]
            fit.add(np.array([p[1] for p in pending]), labels, conf)
        if fit.due():
            _, note = fit.fit(label_free, settings)
            if note:
                self.notes.append(note)

    def rebase(self, label_free: WearNormalisation) -> None:
        """:meth:`LabelWearFit.rebase`, where there is a label fit."""
        if self.label_fit is not None:
            self.label_fit.rebase(label_free)

    @property
    def fitted(self) -> bool:
        """Whether the glove is read through a normalisation fitted to this wear's labels."""
        return self.label_fit is not None and self.label_fit.fitted is not None

    def normalisation(self, label_free: WearNormalisation) -> WearNormalisation:
        """The normalisation to read the glove through, given the readings-only one in use."""
        return label_free if self.label_fit is None else self.label_fit.in_use(label_free)


__all__ = ["GloveWearStage", "LabelFitSettings", "LabelWearFit", "RedonDetector", "RedonSettings"]
