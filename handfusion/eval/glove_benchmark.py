"""Self-calibration on a real stretch-sensor glove: the smart-textile recordings (25 sensors).

For every subject and hand, models are trained on all *other* subjects (that hand), each of their
recordings a wear, and evaluated on this subject's recordings 2+ after calibrating on the first
``calibration_s`` seconds of recording 1:

* ``uncalibrated``: a ridge model on the raw readings;
* ``raw calibrated``: that model calibrated on the window's labels as before per-wear
  normalisation (each sensor's gain and offset under a strong prior, and the head refitted);
* ``normalised``: a ridge model on per-wear normalised readings (each training wear by its own
  readings), the new wear normalised from the calibration window's readings alone (no labels;
  :mod:`~handfusion.sensors.glove.normalisation`);
* ``calibrated``: that normalised model with the wear's normalisation fitted to the window's joint
  labels through the training wears' sensor response
  (:meth:`~handfusion.sensors.glove.normalisation.WearNormalisation.from_labels`, in
  :func:`~handfusion.sensors.glove.calibration.calibrate_wear`; labels that disagree with the
  label-free model are left out); a window with too little motion for that (the hand held still)
  calibrates the raw model instead;
* ``oracle``: a within-subject model: for each evaluated recording, a ridge model trained on every
  other recording of the same subject and hand.

Errors are RMSE in the dataset's own unit and R², per joint channel and overall (RMSE over all
channels, mean R²).  :func:`simulated_dataset` gives the same protocol on the simulated glove
fitted to the smart-textile one (``benchmark-glove --simulated``), to check that both rank the
methods alike.

What the smart-textile recordings are like (measured, 2026-12): the joint channels are the same
trajectory in every recording of a hand, for every subject, and each subject's sensors are close
to one per-sensor affine of another's (gains about 1 : 0.8 : 0.6 for subjects 1 : 2 : 3, residual
about 1 pF of noise).  So the oracle trains on the very motion it is tested on, and a
normalisation over the same seconds of every recording (as the training wears' first seconds)
would match motion for motion; this benchmark normalises training wears over whole recordings,
as for wears whose motion differs, and leaves the rest to the labels.  What that costs the
normalised reader is the window's motion alone (:class:`WindowMotion`, from the labels): on these
recordings the window holds fewer of the trajectory's whole-hand closures than the rest does, and
every sensor's range comes out short alike (``docs/simulator.md``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from itertools import combinations
from pathlib import Path

import numpy as np

from ..io.smarttextile import JOINT_COLUMNS, SENSOR_COLUMNS, TextileRecording, load_dataset
from ..sensors.glove.calibration import CalibrationSettings, GloveCalibrator, calibrate_wear
from ..sensors.glove.normalisation import PERCENTILES
from ..sensors.glove.train import fit_ridge_model, fit_wear_normalised

METHODS = ("uncalibrated", "raw calibrated", "normalised", "calibrated", "oracle")
#: Calibration times of ``benchmark-glove --curve``, s.
CURVE_SECONDS = (2.0, 5.0, 10.0, 20.0, 40.0)
# The recordings run at ~18 Hz (the calibrator's defaults assume 30 Hz depth labels): refit often
# enough that a short calibration is used, holding out one block in five.  On normalised readings
# each sensor's gain and offset is near the identity, and a weak prior lets the labels correct what
# the window's motion got wrong.  Calibrated RMSE of the right hands (subjects 1-3) by prior: after
# 20 s 0.0057 / 0.0067 / 0.0086 at 0.01, 0.0061 / 0.0069 / 0.0088 at 0.1; after 5 s 0.016 / 0.016 /
# 0.028 at 0.01, 0.043 / 0.044 / 0.031 at 0.1, and less stable below 0.01 (0.020 / 0.030 / 0.046 at
# 0.001).  The head is kept (refitting it changes the 20 s figures by under 0.0001).
_SETTINGS = CalibrationSettings(
    block_frames=18, refit_every=36, min_frames=36, min_heldout=18, refit_head=False, affine_prior=0.01, spread_prior=False
)
#: Whether the label-fitted normalisation is refined by each sensor's gain and offset fitted through
#: the model (:class:`GloveCalibrator` with ``_SETTINGS``).  Measured on the six hands: mean calibrated
#: RMSE after 5 s 0.0075 refined, 0.0070 not; after 10, 20 and 40 s equal to 0.0001.
REFINE = False
# Raw readings, a model trained on two other people's hands: the head refitted too, and a strong prior
# on each sensor's gain and offset (the settings before per-wear normalisation).
_RAW_SETTINGS = replace(_SETTINGS, refit_head=True, affine_prior=10.0)


def _rows(recordings: list[TextileRecording]) -> tuple[np.ndarray, np.ndarray]:
    """Stacked complete rows of ``recordings``: sensors ``(n, 25)`` and joint labels ``(n, 21)``."""
    keep = [r.complete_rows() for r in recordings]
    return (
        np.concatenate([r.sensors[k] for r, k in zip(recordings, keep)]),
        np.concatenate([r.joints[k] for r, k in zip(recordings, keep)]),
    )


def _names(sensors, joints) -> tuple:
    """The smart-textile columns' names where the shapes are theirs (generic names otherwise)."""
    if sensors.shape[1] == len(SENSOR_COLUMNS) and joints.shape[1] == len(JOINT_COLUMNS):
        return SENSOR_COLUMNS, JOINT_COLUMNS
    return None, None


def _fit(recordings: list[TextileRecording]):
    sensors, joints = _rows(recordings)
    return fit_ridge_model(sensors, joints, *_names(sensors, joints))


def _fit_normalised(recordings: list[TextileRecording]):
    """A ridge model on per-wear normalised readings, each recording a wear."""
    keep = [r.complete_rows() for r in recordings]
    wears = np.concatenate([np.full(int(k.sum()), i) for i, k in enumerate(keep)])
    sensors, joints = _rows(recordings)
    return fit_wear_normalised(_plain_ridge, sensors, joints, wears, *_names(sensors, joints))


def _plain_ridge(readings, angles, sensor_names, output_names, groups=None):
    """The ridge model without per-wear calibration heads (the wears are already normalised)."""
    return fit_ridge_model(readings, angles, sensor_names, output_names)


def channel_scores(predicted: np.ndarray, truth: np.ndarray) -> dict:
    """RMSE and R² per channel (lists, :data:`JOINT_COLUMNS` order) and overall (RMSE over all, mean R²)."""
    err = predicted - truth
    rmse = np.sqrt(np.mean(err**2, axis=0))
    ss_tot = np.sum((truth - truth.mean(axis=0)) ** 2, axis=0)
    r2 = 1.0 - np.sum(err**2, axis=0) / np.maximum(ss_tot, 1e-12)
    return {
        "rmse": float(np.sqrt(np.mean(err**2))),
        "r2": float(np.mean(r2)),
        "rmse_per_channel": rmse.tolist(),
        "r2_per_channel": r2.tolist(),
    }


@dataclass(frozen=True)
class WindowMotion:
    """What the calibration window's motion alone costs the label-free normalisation.

    Each joint channel is normalised as the readings are (midrange and range of its percentiles,
    :data:`~handfusion.sensors.glove.normalisation.PERCENTILES`), by the window and by the whole
    recording (as the training wears are), and read back through the recording's: the error a
    normalised model would make if each sensor were one joint channel, from the labels alone
    (no glove).  Errors in the dataset's unit, RMSE over the recording's frames and channels.

    Attributes:
        error: that error.
        joint_sd: the channels' sd over the recording (rms over channels), to compare motions.
        common_range: the window's range over the recording's, median over the channels.
        common_error: the error of that common range alone (every channel's range scaled by it).
    """

    error: float
    joint_sd: float
    common_range: float
    common_error: float

    @classmethod
    def of(cls, recording: TextileRecording, calibration_s: float) -> WindowMotion:
        """The first ``calibration_s`` s of ``recording`` against the whole of it (complete rows;
        channels that do not move in the window are left out, as the normalisation keeps the
        population's figures for such sensors; all NaN where none moves)."""
        keep = recording.complete_rows()
        joints, t = recording.joints[keep], recording.time_s[keep]
        window = t < calibration_s
        if window.sum() < 2:
            raise ValueError(f"{recording.path}: fewer than two complete frames in the first {calibration_s:g} s")
        lo_w, hi_w = np.percentile(joints[window], PERCENTILES, axis=0)
        lo, hi = np.percentile(joints, PERCENTILES, axis=0)
        moving = (hi > lo) & (hi_w > lo_w)
        if not moving.any():
            return cls(np.nan, np.nan, np.nan, np.nan)
        y = joints[:, moving]
        mid_w, span_w = 0.5 * (lo_w + hi_w)[moving], (hi_w - lo_w)[moving]
        mid, span = 0.5 * (lo + hi)[moving], (hi - lo)[moving]
        common = float(np.median(span_w / span))
        back = mid + span * (y - mid_w) / span_w
        return cls(
            error=float(np.sqrt(np.mean((back - y) ** 2))),
            joint_sd=float(np.sqrt(np.mean(y.std(axis=0) ** 2))),
            common_range=common,
            common_error=float(np.sqrt(np.mean(((y - mid) * (1.0 / common - 1.0)) ** 2))),
        )


@dataclass(frozen=True)
class HandResult:
    subject: str
    hand: str
    calibration_frames: int
    evaluation_frames: int
    scores: dict  # method -> channel_scores
    curve: dict = field(default_factory=dict)  # calibration s -> calibrated channel_scores
    pools: dict = field(default_factory=dict)  # training subjects -> calibrated RMSE, mean over the pools of that size
    window: WindowMotion | None = None  # what the calibration window's motion alone costs the normalisation

    def to_json(self) -> dict:
        out = {m: self.scores[m] for m in METHODS} | {
            "calibration_frames": self.calibration_frames,
            "evaluation_frames": self.evaluation_frames,
        }
        if self.curve:
            out["curve"] = {f"{t:g}": v for t, v in self.curve.items()}
        if self.pools:
            out["calibrated_rmse_by_training_subjects"] = {str(k): v for k, v in self.pools.items()}
        if self.window is not None:  # NaN (no motion in the window) as null: JSON has no NaN
            out["window_motion"] = {k: v if np.isfinite(v) else None for k, v in asdict(self.window).items()}
        return out


def _calibrate(raw, base, first: TextileRecording, sensors, seconds: float):
    """``base`` (normalised) calibrated on the first ``seconds`` of ``first`` (``raw`` where the window
    cannot be normalised): ``(labelled frames, label-free angles, calibrated angles)`` at ``sensors``."""
    early = first.complete_rows() & (first.time_s < seconds)
    wear = calibrate_wear(
        base,
        first.sensors[early],
        first.joints[early],
        settings=_SETTINGS,
        raw=raw,
        raw_settings=_RAW_SETTINGS,
        refine=REFINE,
    )
    return int(early.sum()), wear.label_free.predict(sensors).angles, wear.calibrator.predict(sensors).angles


def evaluate_hand(dataset, subject: str, hand: str, calibration_s: float, curve_s=(), pools: bool = False) -> HandResult:
    """Train on the other subjects, calibrate on this subject's first seconds, evaluate the rest.

    ``curve_s``: further calibration times (s) whose calibrated scores go to :attr:`HandResult.curve`;
    ``pools``: also the calibrated RMSE with 1, 2, ... of the other subjects to train on (the mean
    over every pool of that size; :attr:`HandResult.pools`).
    """
    names = [s for s in dataset if s != subject and dataset[s][hand]]
    own = dataset[subject][hand]
    if not names:
        raise ValueError(f"{subject} {hand}: no other subject to train on")
    if len(own) < 2:
        raise ValueError(f"{subject} {hand}: needs at least two recordings (one to calibrate on, one to evaluate)")

    def models(pool):
        others = [r for s in pool for r in dataset[s][hand]]
        return _fit(others), _fit_normalised(others)

    raw, base = models(names)
    first = own[0]
    evaluated = [_rows([rec]) for rec in own[1:]]
    sensors = np.concatenate([e[0] for e in evaluated])
    truth = np.concatenate([e[1] for e in evaluated])
    frames, normalised, cal = _calibrate(raw, base, first, sensors, calibration_s)
    early = first.complete_rows() & (first.time_s < calibration_s)
    raw_cal = GloveCalibrator(raw, _RAW_SETTINGS)
    raw_cal.update(first.sensors[early], first.joints[early], refit=False)
    raw_cal.update(np.empty((0, raw.n_sensors)), np.empty((0, raw.n_outputs)), refit=True)
    oracle = np.concatenate(
        [_fit([r for j, r in enumerate(own) if j != k]).predict(e[0]).angles for k, e in enumerate(evaluated, start=1)]
    )
    predictions = {
        "uncalibrated": raw.predict(sensors).angles,
        "raw calibrated": raw_cal.predict(sensors).angles,
        "normalised": normalised,
        "calibrated": cal,
        "oracle": oracle,
    }
    scores = {m: channel_scores(predictions[m], truth) for m in METHODS}
    curve = {float(t): channel_scores(_calibrate(raw, base, first, sensors, t)[2], truth) for t in curve_s}
    by_size = {}
    if pools:
        for k in range(1, len(names)):  # (all of them: the scores above)
            rmse = [
                channel_scores(_calibrate(*models(pool), first, sensors, calibration_s)[2], truth)["rmse"]
                for pool in combinations(names, k)
            ]
            by_size[k] = float(np.mean(rmse))
        by_size[len(names)] = scores["calibrated"]["rmse"]
    window = WindowMotion.of(first, calibration_s) if frames >= 2 else None
    return HandResult(subject, hand, frames, len(truth), scores, curve, by_size, window)


def run_benchmark(data_dir, calibration_s: float = 20.0, curve_s=(), dataset=None, pools: bool = False) -> list[HandResult]:
    """Every subject and hand found in ``data_dir`` (or the given ``dataset``; ``curve_s`` and
    ``pools``: see :func:`evaluate_hand`)."""
    dataset = load_dataset(data_dir) if dataset is None else dataset
    if len(dataset) < 2:
        raise ValueError(f"{data_dir}: needs at least two subjects (train on the others)")
    return [
        evaluate_hand(dataset, s, hand, calibration_s, curve_s, pools)
        for s in dataset
        for hand in ("right", "left")
        if dataset[s][hand]
    ]


def simulated_dataset(
    subjects: int = 3,
    recordings: int = 5,
    seconds: float = 50.0,
    rate_hz: float = 18.0,
    seed: int = 0,
    glove=None,
    spread=None,
) -> dict[str, dict[str, list[TextileRecording]]]:
    """The smart-textile protocol on the simulated glove fitted to that glove
    (:meth:`~handfusion.sim.glove.GloveSimulator.smart_textile`; 44 sensors, the 20 articulation
    angles in rad): per subject (unseen simulated users) one wear
    (:meth:`~handfusion.sim.glove.WearSpread.smart_textile`, as the real subjects' recordings share
    theirs) and ``recordings`` sessions of ``seconds`` of natural motion at ``rate_hz``, right hand;
    every session of every subject the same gestures at the same times, as every real recording
    of a hand carries the same joint trajectory.  ``glove`` (a
    :class:`~handfusion.sim.glove.GloveSimulator`) and ``spread`` (a
    :class:`~handfusion.sim.glove.WearSpread`): other than those presets."""
    from ..sensors.glove.data import EVAL_USERS, simulate_wear
    from ..sim.glove.simulator import GloveSimulator
    from ..sim.glove.wear import GloveWear, WearSpread

    rng = np.random.default_rng([seed, 0x5A77])
    glove = GloveSimulator.smart_textile() if glove is None else glove
    spread = WearSpread.smart_textile() if spread is None else spread
    dataset = {}
    for i, user in enumerate(EVAL_USERS[:subjects]):  # simulated subjects, each vectorised over its frames
        wear = GloveWear.sample(rng, glove.n_sensors, spread)
        recs = []
        for k in range(recordings):
            motion = np.random.default_rng([seed, 0x5A77, 1])  # the same trajectory each time
            rec = simulate_wear(user, seconds, rng, glove, rate_hz=rate_hz, wear=wear, motion_rng=motion)
            n = len(rec.t)
            recs.append(
                TextileRecording(
                    Path(f"simulated/subject{i + 1}/random{k + 1}_r.csv"),
                    f"simulated{i + 1}",
                    "right",
                    k + 1,
                    rec.t,
                    rec.readings.astype(float),
                    np.full((n, 4), np.nan),
                    rec.angles,
                    np.full((n, 4), np.nan),
                )
            )
        dataset[f"simulated{i + 1}"] = {"right": recs, "left": []}
    return dataset


def ranking(results: list[HandResult]) -> tuple[str, ...]:
    """The methods from best to worst by mean RMSE over subjects and hands."""
    mean = {m: float(np.mean([r.scores[m]["rmse"] for r in results])) for m in METHODS}
    return tuple(sorted(METHODS, key=mean.get))


def results_json(results: list[HandResult]) -> dict:
    """``{"subjects": {subject: {hand: {method: {"rmse", "r2", ...}}}}}``."""
    out: dict = {"subjects": {}, "channels": list(JOINT_COLUMNS), "methods": list(METHODS)}
    for r in results:
        out["subjects"].setdefault(r.subject, {})[r.hand] = r.to_json()
    return out


def _against_oracle(results, title: str, columns, rmse, label: str) -> list[str]:
    """A titled table of calibrated RMSE (and / oracle) per subject and hand, a column per ``columns``
    (headed by ``label.format(column)``); ``rmse(result, column)``, None for an empty cell."""
    rows = ["", title, f"{'subject':<12}{'hand':<7}" + "".join(f"{label.format(c):>16}" for c in columns)]
    for r in results:
        oracle = r.scores["oracle"]["rmse"]
        cells = [rmse(r, c) for c in columns]
        rows.append(
            f"{r.subject:<12}{r.hand:<7}"
            + "".join(f"{v:>9.4f} ({v / oracle:4.2f})" if v is not None else f"{'-':>16}" for v in cells)
        )
    return rows


def format_results(
    results: list[HandResult], calibration_s: float, glove: str = "Real stretch-sensor glove (25 sensors, 21 joint channels)"
) -> str:
    """The table (RMSE and R² per method, calibrated / oracle) and, if measured, the convergence curve;
    ``glove`` names the recordings in its title."""
    rows = [
        f"{glove}: train on other subjects, calibrate on the first {calibration_s:g} s of recording 1, evaluate on recordings 2+",
        f"{'subject':<12}{'hand':<7}{'cal frames':>11}"
        + "".join(f"{m + ' RMSE':>19}{'R2':>7}" for m in METHODS)
        + f"{'cal/oracle':>12}",
    ]
    for r in results:
        s = r.scores
        rows.append(
            f"{r.subject:<12}{r.hand:<7}{r.calibration_frames:>11}"
            + "".join(f"{s[m]['rmse']:>19.4f}{s[m]['r2']:>7.3f}" for m in METHODS)
            + f"{s['calibrated']['rmse'] / s['oracle']['rmse']:>12.2f}"
        )
    mean = {m: (np.mean([r.scores[m]["rmse"] for r in results]), np.mean([r.scores[m]["r2"] for r in results])) for m in METHODS}
    rows.append(
        f"{'mean':<30}"
        + "".join(f"{mean[m][0]:>19.4f}{mean[m][1]:>7.3f}" for m in METHODS)
        + f"{mean['calibrated'][0] / mean['oracle'][0]:>12.2f}"
    )
    rows.append("methods from best to worst: " + " < ".join(ranking(results)))
    windows = [r.window for r in results if r.window is not None and np.isfinite(r.window.error)]
    if windows:
        w = {k: np.mean([getattr(x, k) for x in windows]) for k in ("error", "joint_sd", "common_range", "common_error")}
        rows.append(
            f"the window's motion alone (each joint channel normalised by the first {calibration_s:g} s and read back through "
            f"its whole recording's normalisation): RMSE {w['error']:.4f}, {w['error'] / w['joint_sd']:.3f} of the channels' sd "
            f"{w['joint_sd']:.3f}; the window's range {w['common_range']:.3f} of the recording's, which alone costs "
            f"{w['common_error']:.4f}"
        )
    times = sorted({t for r in results for t in r.curve})
    if times:
        rows += _against_oracle(
            results, "calibrated RMSE (and / oracle) after s of calibration:", times, lambda r, t: r.curve[t]["rmse"], "{:g}"
        )
    sizes = sorted({k for r in results for k in r.pools})
    if sizes:
        rows += _against_oracle(
            results,
            "calibrated RMSE (and / oracle) by the number of other subjects trained on (mean over the pools of that size):",
            sizes,
            lambda r, k: r.pools.get(k),
            "{:d}",
        )
        means = [np.mean([r.pools[k] for r in results if k in r.pools]) for k in sizes]
        rows.append(f"{'mean':<19}" + "".join(f"{m:>16.4f}" for m in means))
    return "\n".join(rows)
