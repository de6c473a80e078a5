"""A glove's per-wear normalisation followed while streaming (:class:`WearNormaliser`): measured on
the wear's trailing readings from its first seconds on, following slow drift, a jump of most sensors
taken for a re-donning.  The normalisation of one window is :mod:`.normalisation`'s.

Split from :mod:`.normalisation` (the values and their measurement) as the tracker's stage.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .normalisation import NormalisationSettings, WearNormalisation


@dataclass(frozen=True)
class OnlineNormalisationSettings:
    """How :class:`WearNormaliser` follows a wear while streaming.

    Attributes:
        rate_hz: the glove's frame rate, Hz.
        window_s: the trailing window of the wear's readings the normalisation is measured on, s
            (it slides: slow drift is followed).
        min_window_s: a new wear's first normalisation waits for this much of it, s.
        step_s: the normalisation is re-measured (and a re-donning looked for) this often, s.
        redon_s: the stretch of recent readings whose median is checked for a jump, s.
        redon_ranges: a sensor has jumped when that median lies further than this many of its ranges
            from its midrange (natural motion keeps it within half a range).
        redon_share: a re-donning is a jump of at least this share of the usable sensors.
        min_coverage: once the wear has a normalisation, a later window replaces it only if its
            median sensor range is at least this share of the one in use: a hand holding an object
            or at rest for much of the window does not move through its range, which is no drift.
        min_measured_share: the wear counts as measured (:attr:`WearNormaliser.measured`) once its
            normalisation measured the range of at least this share of the usable sensors.
        window: the checks of each window (:class:`NormalisationSettings`).
    """

    rate_hz: float = 60.0
    window_s: float = 60.0
    min_window_s: float = 10.0
    step_s: float = 1.0
    redon_s: float = 1.0
    redon_ranges: float = 1.0
    redon_share: float = 0.5
    min_coverage: float = 0.8
    min_measured_share: float = 0.9
    window: NormalisationSettings = NormalisationSettings()

    def __post_init__(self):
        if not (self.rate_hz > 0 and self.window_s > 0 and self.step_s > 0 and self.redon_s > 0):
            raise ValueError(f"OnlineNormalisationSettings need positive rate and durations, got {self}")
        if not (0 < self.min_window_s <= self.window_s and self.redon_s <= self.window_s):
            raise ValueError(f"min_window_s and redon_s must lie in (0, window_s], got {self}")
        if not (self.redon_ranges > 0 and 0 < self.redon_share <= 1 and 0 <= self.min_measured_share <= 1):
            raise ValueError(f"redon_ranges must be positive, redon_share in (0, 1] and min_measured_share in [0, 1], got {self}")

    def frames(self, seconds: float) -> int:
        return max(int(round(seconds * self.rate_hz)), 1)


class WearNormaliser:
    """A glove's per-wear normalisation followed while streaming: ``push(readings (n, S) pF)``.

    :attr:`normalisation` is the one in use: ``initial`` (e.g. the model's
    :meth:`~.model.GloveModel.population_normalisation`, or a user's last wear) until
    ``min_window_s`` of the wear has been seen with enough motion, then re-measured every
    ``step_s`` over the trailing ``window_s`` of this wear (following slow drift).  A jump of most
    sensors' recent median away from their normalisation is a **re-donning** (the glove taken off
    and put on again, or a reconnect): :attr:`wear` counts up, :attr:`jump` says what jumped (the
    tracker notes it, with the re-donnings found otherwise: :meth:`start_wear`), the offsets move
    with the jump at once and the ranges are kept until the new wear has been seen for
    ``min_window_s``.  :attr:`notes` holds what the normalisation could not do (too little motion,
    a sensor left out); :attr:`version` counts the normalisations adopted.

    Chunk-invariant: the same readings give the same states however they are split into pushes.
    """

    def __init__(
        self,
        initial: WearNormalisation,
        settings: OnlineNormalisationSettings = OnlineNormalisationSettings(),
        expected_range_pf=None,
    ):
        self.settings = settings
        self.expected_range_pf = None if expected_range_pf is None else np.asarray(expected_range_pf, float)
        self.normalisation = initial
        self.wear = 0
        self.version = 0
        self.jump = ""  # the last re-donning this found: what jumped
        self.notes: list[str] = []
        self._ring = np.full((settings.frames(settings.window_s), initial.n_sensors), np.nan)
        self._frames = 0  # frames pushed so far
        self._wear_start = 0  # the frame this wear began at
        self._measured = False  # whether this wear has a normalisation of its own yet

    def push(self, readings) -> None:
        """Readings ``(n, S)`` pF (or ``(S,)``), in time order; NaN for a missing reading."""
        x = np.atleast_2d(np.asarray(readings, float))
        if x.ndim != 2 or x.shape[1] != self.normalisation.n_sensors:
            raise ValueError(f"glove readings must be (n, {self.normalisation.n_sensors}) pF, got shape {np.shape(readings)}")
        step, start = self.settings.frames(self.settings.step_s), 0
        while start < len(x):  # runs between updates: one a step of readings, not per frame
            k = self._frames
            if k % step == 0 and k > 0:
                self._update()  # from the frames before k
            stop = min(len(x), start + step - k % step)
            self._ring[np.arange(k, k + stop - start) % len(self._ring)] = x[start:stop]
            self._frames += stop - start
            start = stop

    def _wear_rows(self, seconds: float) -> np.ndarray:
        """This wear's frames of the last ``seconds`` (at most the window), oldest first."""
        n = min(self.settings.frames(seconds), len(self._ring), self._frames - self._wear_start)
        return self._ring[np.arange(self._frames - n, self._frames) % len(self._ring)]

    def _update(self) -> None:
        cfg, norm = self.settings, self.normalisation
        recent = self._wear_rows(cfg.redon_s)
        use = norm.usable
        # Only a wear with a normalisation of its own can be left: before that, readings far from the
        # initial normalisation are this wear differing from it.
        if self._measured and len(recent) >= cfg.frames(cfg.redon_s) and use.any():
            with np.errstate(all="ignore"):
                median = np.nanmedian(recent, axis=0)
                moved = np.abs(median - norm.midrange_pf) / norm.range_pf
            jumped = use & np.isfinite(moved) & (moved > cfg.redon_ranges)
            if jumped.sum() >= cfg.redon_share * use.sum():
                self.jump = f"{int(jumped.sum())} of {int(use.sum())} sensors' readings jumped"
                self._redon(median)
                return
        seen = self._frames - self._wear_start
        if seen < cfg.frames(cfg.min_window_s):
            return
        if self._measured:
            window, expected = replace(cfg.window, min_motion=cfg.min_coverage), norm.range_pf
        else:
            window, expected = cfg.window, self.expected_range_pf
        fresh = WearNormalisation.from_readings(self._wear_rows(cfg.window_s), window, expected, norm)
        if fresh.kept_previous:
            if not self._measured and fresh.note not in self.notes[-1:]:
                self.notes.append(f"{self._frames / cfg.rate_hz:.1f} s: glove normalisation: {fresh.note}")
            return
        self.normalisation, self._measured = fresh, True
        self.version += 1

    @property
    def measured_on_wear(self) -> bool:
        """Whether the normalisation in use was measured on this wear's own readings."""
        return self._measured

    @property
    def measured(self) -> bool:
        """Whether the normalisation in use was measured on this wear's own readings, the ranges of
        ``min_measured_share`` of its sensors included (else it is the initial one, the wear
        before's moved by a jump, or one whose sensors mostly did not move through their range)."""
        return self._measured and self.normalisation.measured_share >= self.settings.min_measured_share

    def start_wear(self, seconds_ago: float = 0.0) -> bool:
        """A re-donning told otherwise (e.g. the sensors' cross-pattern, :mod:`handfusion.fusion.glove_wear`),
        begun ``seconds_ago`` s: the new wear is read through the last one's normalisation until it has
        been seen for ``min_window_s`` (unlike a jump, such a re-donning moves no sensor far enough for
        a short median to tell its offset from the pose).  False (nothing done) while this wear has no
        normalisation of its own yet (a new wear has begun already)."""
        if not self._measured:
            return False
        self.wear += 1
        back = min(self.settings.frames(seconds_ago) if seconds_ago > 0 else 0, self._frames - self._wear_start)
        self._wear_start, self._measured = self._frames - back, False
        return True

    def _redon(self, median) -> None:
        cfg, norm = self.settings, self.normalisation
        self.wear += 1
        # The offsets move with the jump now (the recent median against the one before it); the ranges
        # wait for the new wear's motion.
        before = self._wear_rows(cfg.window_s)[: -cfg.frames(cfg.redon_s)]
        with np.errstate(all="ignore"):
            reference = np.nanmedian(before, axis=0) if len(before) else norm.midrange_pf
        shift = np.where(np.isfinite(median) & np.isfinite(reference), median - reference, 0.0)
        self.normalisation = WearNormalisation(norm.midrange_pf + shift, norm.range_pf, norm.faults, norm.frames)
        self.version += 1
        self._wear_start = self._frames - self.settings.frames(cfg.redon_s)
        self._measured = False


__all__ = ["OnlineNormalisationSettings", "WearNormaliser"]
