"""The glove's self-calibration, evaluated on simulated unseen users wearing the glove afresh.

Per user (from :data:`~.data.EVAL_USERS`, none of them in training) and wearing, one continuous
simulated session: depth-like labels while the hand is visible during the first seconds
calibrate a :class:`~.calibration.GloveCalibrator`; the glove alone is then scored on a later
window (minutes 2-4 by default) against the true angles.  Three mappings per model:

* **uncalibrated**: the trained model as shipped (a model on per-wear normalised readings with the
  wear's normalisation from the calibration window's readings, no labels);
* **calibrated**: after ``calibration_s`` seconds of depth labels (30 Hz, confidence 0.8-1), the
  readings drift-corrected by a :class:`~.drift.DriftTracker` from the moment the glove is on (for
  a normalised model bounded by the wear's ranges; the report adds the same calibration without it);
* **oracle**: the same model family calibrated on the true angles of the same wearing, plenty of
  them (5 minutes around the test window at 30 Hz), never the test frames, on the same
  drift-corrected readings.  Because its truth
  lies on both sides of the test window it also averages out the sensors' drift; the report adds
  an oracle given only the truth before the test window for comparison.

And the error against the calibration time (each point one calibration on the first seconds of
labels, in one batch), and inference speed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import spearmanr

from .calibration import CalibrationSettings, GloveCalibrator
from .data import DEPTH_HZ, EVAL_USERS, GLOVE_HZ, depth_labels, simulate_wear
from .drift import DriftSettings, DriftTracker
from .model import GloveModel, RidgeGloveModel
from .normalisation import WearNormalisation

#: Targets of issue 5: calibrated error over oracle, and over uncalibrated.
TARGET_VS_ORACLE = 1.3
TARGET_VS_UNCALIBRATED = 0.5
#: The oracle sees plenty of truth: no forgetting, weak priors, big buffers, and the head refitted.
ORACLE_SETTINGS = CalibrationSettings(
    forgetting=1.0,
    buffer_frames=20000,
    heldout_frames=4000,
    affine_prior=1.0,
    head_prior=10.0,
    max_fit_frames=2000,
    refit_head=True,
    spread_prior=False,
)


@dataclass(frozen=True)
class EvaluationConfig:
    """What to evaluate.  Times in seconds from when the glove was put on."""

    users: tuple[int, ...] = tuple(EVAL_USERS[:6])
    wears_per_user: int = 1
    calibration_s: float = 60.0
    test_window_s: tuple[float, float] = (120.0, 240.0)
    oracle_windows_s: tuple[tuple[float, float], ...] = ((0.0, 120.0), (240.0, 420.0))
    curve_s: tuple[float, ...] = (0.0, 5.0, 10.0, 20.0, 30.0, 60.0, 120.0)
    seed: int = 0

    @property
    def duration_s(self) -> float:
        return max([self.test_window_s[1], self.calibration_s, *self.curve_s, *(w[1] for w in self.oracle_windows_s)])


@dataclass(frozen=True, eq=False)
class ModelEvaluation:
    """Absolute errors of one model (rad), per wearing and output: ``(W, D)`` each.

    ``curve (len(curve_s), W)`` holds the mean error over outputs after each calibration time.
    ``spearman`` is the rank correlation of the calibrated confidence and absolute error.
    ``oracle_past`` is the oracle given only the truth before the test window (no later frames);
    ``without_drift`` the calibrated mapping on the raw readings (no :class:`~.drift.DriftTracker`;
    None when the evaluation ran on raw readings anyway).
    """

    name: str
    output_names: tuple[str, ...]
    uncalibrated: np.ndarray
    calibrated: np.ndarray
    oracle: np.ndarray
    curve: np.ndarray
    spearman: float
    frames_per_s: float
    oracle_past: np.ndarray | None = None
    without_drift: np.ndarray | None = None

    @property
    def ratio_vs_oracle(self) -> float:
        return float(self.calibrated.mean() / self.oracle.mean())

    @property
    def ratio_vs_uncalibrated(self) -> float:
        return float(self.calibrated.mean() / self.uncalibrated.mean())


@dataclass(frozen=True, eq=False)
class CalibrationEvaluation:
    config: EvaluationConfig
    models: tuple[ModelEvaluation, ...]
    seconds: float = 0.0
    notes: dict = field(default_factory=dict)

    def format(self) -> str:
        """The per-output table (degrees), the targets and the error-versus-calibration-time curve."""
        c = self.config
        lines = [
            f"Glove self-calibration on {len(c.users)} unseen users x {c.wears_per_user} fresh wearings "
            f"(users {min(c.users)}-{max(c.users)}); calibration: {c.calibration_s:.0f} s of depth labels at "
            f"{DEPTH_HZ:.0f} Hz; test: glove only, {c.test_window_s[0]:.0f}-{c.test_window_s[1]:.0f} s after donning; "
            f"oracle: true angles of the same wearing in "
            + " + ".join(f"{a:.0f}-{b:.0f} s" for a, b in c.oracle_windows_s)
            + ".",
            "Angle MAE in degrees (uncal = as shipped, cal = after calibration, orc = oracle).",
            "",
        ]
        head = f"{'DOF':<22}" + "".join(f"{m.name + ' uncal':>14}{'cal':>7}{'orc':>7}" for m in self.models)
        lines += [head, "-" * len(head)]
        names = self.models[0].output_names
        for j, name in enumerate(names):
            row = f"{name:<22}"
            for m in self.models:
                row += f"{math.degrees(m.uncalibrated[:, j].mean()):>14.2f}{math.degrees(m.calibrated[:, j].mean()):>7.2f}"
                row += f"{math.degrees(m.oracle[:, j].mean()):>7.2f}"
            lines.append(row)
        lines.append("-" * len(head))
        row = f"{'mean':<22}"
        for m in self.models:
            row += f"{math.degrees(m.uncalibrated.mean()):>14.2f}{math.degrees(m.calibrated.mean()):>7.2f}{math.degrees(m.oracle.mean()):>7.2f}"
        lines += [row, ""]
        for m in self.models:
            r_o, r_u = m.ratio_vs_oracle, m.ratio_vs_uncalibrated
            lines.append(
                f"{m.name}: calibrated / oracle = {r_o:.3f} (target <= {TARGET_VS_ORACLE}: "
                f"{'met' if r_o <= TARGET_VS_ORACLE else 'NOT met'}); calibrated / uncalibrated = {r_u:.3f} "
                f"(target <= {TARGET_VS_UNCALIBRATED}: {'met' if r_u <= TARGET_VS_UNCALIBRATED else 'NOT met'}); "
                f"confidence vs |error| Spearman rho {m.spearman:+.2f}"
            )
            if m.without_drift is not None:
                lines.append(
                    f"  (calibrated without drift tracking: {math.degrees(m.without_drift.mean()):.2f} deg, "
                    f"/ oracle = {m.without_drift.mean() / m.oracle.mean():.3f}, / uncalibrated = "
                    f"{m.without_drift.mean() / m.uncalibrated.mean():.3f})"
                )
            if m.oracle_past is not None:
                lines.append(
                    f"  (oracle on the truth before the test window only, {c.oracle_windows_s[0][0]:.0f}-"
                    f"{c.test_window_s[0]:.0f} s: {math.degrees(m.oracle_past.mean()):.2f} deg; calibrated / it = "
                    f"{m.calibrated.mean() / m.oracle_past.mean():.3f})"
                )
        lines += ["", "Error versus calibration time (mean angle MAE, degrees, test window as above):"]
        lines.append(f"{'calibration s':<16}" + "".join(f"{m.name:>10}" for m in self.models))
        for k, t in enumerate(c.curve_s):
            lines.append(f"{t:<16.0f}" + "".join(f"{math.degrees(m.curve[k].mean()):>10.2f}" for m in self.models))
        lines += ["", "Inference speed (batched, this CPU):"]
        for m in self.models:
            lines.append(f"  {m.name}: {m.frames_per_s:,.0f} frames/s")
        if self.seconds:
            lines.append(f"\n({self.seconds:.0f} s; seed {c.seed})")
        return "\n".join(lines)


def inference_speed(model: GloveModel, readings, repeats: int = 3) -> float:
    """Frames per second of :meth:`GloveModel.predict` on ``readings (n, S)`` (best of ``repeats``)."""
    best = math.inf
    for _ in range(repeats):  # timing repeats
        start = time.perf_counter()
        model.predict(readings)
        best = min(best, time.perf_counter() - start)
    return len(readings) / best


def evaluate_calibration(
    models: dict,
    config: EvaluationConfig = EvaluationConfig(),
    progress: bool = False,
    settings: CalibrationSettings = CalibrationSettings(),
    drift: DriftSettings | None = DriftSettings(rate_hz=GLOVE_HZ),
) -> CalibrationEvaluation:
    """Evaluate ``{name: GloveModel}`` on the same simulated wearings (see the module docstring);
    ``drift`` None calibrates and tests on the raw readings."""
    start = time.perf_counter()
    runs = [(u, k) for u in config.users for k in range(config.wears_per_user)]
    if progress:
        from tqdm import tqdm

        runs = tqdm(runs, desc="evaluating glove calibration", unit="wear", leave=False)
    results = {
        name: {"unc": [], "cal": [], "orc": [], "past": [], "curve": [], "conf": [], "err": [], "raw": []} for name in models
    }
    speed_frames = None
    for user, k in runs:  # one simulated wearing per run, each vectorised
        rng = np.random.default_rng([config.seed, user, k, 0x6A1])
        rec = simulate_wear(user, config.duration_s, rng)
        labels = depth_labels(rec, rng, 0.0, max(config.calibration_s, *config.curve_s))
        label_t = rec.t[labels.frames]
        test = rec.window(*config.test_window_s)
        truth = rec.angles[test]
        oracle_rows = np.zeros(len(rec.t), bool)
        for a, b in config.oracle_windows_s:
            oracle_rows |= rec.window(a, b)
        oracle_rows &= ~test
        step = max(int(round(len(rec.t) / config.duration_s / DEPTH_HZ)), 1)
        oracle_rows &= (np.arange(len(rec.t)) % step) == 0
        past_rows = oracle_rows & (rec.t < config.test_window_s[0])
        if speed_frames is None:
            speed_frames = np.tile(rec.readings, (max(1, 100000 // len(rec.readings) + 1), 1))[:100000]
        for name, model in models.items():
            r = results[name]
            raw, wear = rec.readings, None
            if model.wear_normalised:  # normalised from the calibration window's readings, without labels
                population = model.population_normalisation()
                early = raw[rec.t < config.calibration_s]
                wear = WearNormalisation.from_readings(early, expected_range_pf=population.range_pf, previous=population)
                model = model.for_wear(wear)
            x = raw if drift is None else DriftTracker(model, drift, wear).push(raw)  # the glove on since t = 0
            r["unc"].append(np.abs(model.predict(raw[test]).angles - truth).mean(axis=0))
            curve = []
            for t_cal in sorted({*config.curve_s, config.calibration_s}):
                if t_cal <= 0:
                    curve.append(r["unc"][-1].mean())
                    continue
                cal = _calibrated(model, x, labels, label_t < t_cal, settings)
                est = cal.predict(x[test])
                err = np.abs(est.angles - truth)
                if t_cal in config.curve_s:
                    curve.append(err.mean())
                if t_cal == config.calibration_s:
                    r["cal"].append(err.mean(axis=0))
                    r["conf"].append(est.confidence)
                    r["err"].append(err)
                    if drift is not None:  # the same calibration on the raw readings, for comparison
                        static = _calibrated(model, raw, labels, label_t < t_cal, settings)
                        r["raw"].append(np.abs(static.predict(raw[test]).angles - truth).mean(axis=0))
            r["curve"].append(curve)
            oracle = GloveCalibrator(model, ORACLE_SETTINGS)
            oracle.update(x[oracle_rows], rec.angles[oracle_rows], refit=True)
            r["orc"].append(np.abs(oracle.predict(x[test]).angles - truth).mean(axis=0))
            past = GloveCalibrator(model, ORACLE_SETTINGS)
            past.update(x[past_rows], rec.angles[past_rows], refit=True)
            r["past"].append(np.abs(past.predict(x[test]).angles - truth).mean(axis=0))
    out = []
    for name, model in models.items():
        r = results[name]
        conf, err = np.concatenate(r["conf"]).ravel(), np.concatenate(r["err"]).ravel()
        rho = float(spearmanr(conf, err).statistic) if len(conf) > 2 else float("nan")
        out.append(
            ModelEvaluation(
                name=name,
                output_names=model.output_names,
                uncalibrated=np.array(r["unc"]),
                calibrated=np.array(r["cal"]),
                oracle=np.array(r["orc"]),
                curve=np.array(r["curve"]).T,
                spearman=rho,
                # (a per-wear normalised model reads pF through a wear's normalisation: the same cost)
                frames_per_s=inference_speed(
                    model.for_wear(model.population_normalisation()) if model.wear_normalised else model, speed_frames
                ),
                oracle_past=np.array(r["past"]),
                without_drift=np.array(r["raw"]) if r["raw"] else None,
            )
        )
    return CalibrationEvaluation(config, tuple(out), time.perf_counter() - start)


def evaluate_glove_models(
    config: EvaluationConfig = EvaluationConfig(),
    *,
    normalised: bool = False,
    layout: GloveModel | None = None,
    ridge: GloveModel | None = None,
    drift_tracking: bool = True,
    progress: bool = False,
) -> CalibrationEvaluation:
    """The ridge baseline and the layout network side by side on ``config``'s wearings (what
    ``evaluate-glove`` prints): the shipped ones on raw or per-wear ``normalised`` readings unless
    ``layout`` / ``ridge`` are given; ``drift_tracking`` False calibrates on the raw readings."""
    layout = GloveModel.default(normalised=normalised) if layout is None else layout
    ridge = RidgeGloveModel.default(normalised=normalised) if ridge is None else ridge
    drift = DriftSettings(rate_hz=GLOVE_HZ) if drift_tracking else None
    return evaluate_calibration({"ridge": ridge, "layout": layout}, config, progress=progress, drift=drift)


def _calibrated(model, readings, labels, rows, settings) -> GloveCalibrator:
    cal = GloveCalibrator(model, settings)
    if rows.any():
        frames = labels.frames[rows]
        cal.update(readings[frames], labels.angles[rows], labels.confidence[rows], refit=True)
    return cal
