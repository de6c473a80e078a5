"""The glove estimator: the shipped model, self-calibration from depth labels, faults and files.

Every simulated user here is unseen: the shipped models were trained on users 100-199.
"""

from __future__ import annotations

import argparse
import json
import pickle

import numpy as np
import pytest
from scipy.stats import spearmanr

from handfusion import conventions as cv
from handfusion.sensors.glove import (
    CalibrationError,
    CalibrationSettings,
    GloveCalibrator,
    GloveModel,
    GloveModelError,
    LayoutGloveModel,
    RidgeGloveModel,
    load_glove_model,
)
from handfusion.sensors.glove.calibration import run_refit
from handfusion.sensors.glove.cli import add_commands
from handfusion.sensors.glove.data import TRAIN_USERS, depth_labels, simulate_wear
from handfusion.sensors.glove.normalisation import WearNormalisation
from handfusion.sensors.glove.train import fit_ridge_model
from handfusion.sim.glove import SensorLayout

DEG = np.pi / 180.0
CAL_S, TEST_S, ORACLE_S = (0.0, 40.0), (60.0, 120.0), (120.0, 240.0)


def mae(estimate, truth) -> float:
    return float(np.abs(estimate - truth).mean())


@pytest.fixture(scope="module")
def model() -> GloveModel:
    return GloveModel.default()


@pytest.fixture(scope="module")
def wear():
    """One unseen user in a fresh wearing: 4 minutes of glove readings with truth, and depth labels."""
    rng = np.random.default_rng(2024)
    rec = simulate_wear(7, ORACLE_S[1], rng)
    labels = depth_labels(rec, rng, *CAL_S)
    test = rec.window(*TEST_S)
    return rec, labels, test


@pytest.fixture(scope="module")
def calibrated(model, wear):
    rec, labels, _ = wear
    cal = GloveCalibrator(model)
    report = cal.update(rec.readings[labels.frames], labels.angles, labels.confidence)
    return cal, report


def test_shipped_models_load_and_predict_sensible_angles_for_an_unseen_user(model, wear):
    rec, _, test = wear
    assert 7 not in TRAIN_USERS
    assert isinstance(model, LayoutGloveModel) and model.n_sensors == 44
    assert model.output_names == cv.ARTICULATION_NAMES and model.sensor_names == SensorLayout.default().names
    assert model.n_parameters * 4 < 2e6  # float32 weights under 2 MB
    est = model.predict(rec.readings[test])
    assert est.angles.shape == est.confidence.shape == (test.sum(), 20)
    assert np.all((est.confidence >= 0) & (est.confidence <= 1)) and est.bad_sensors == ()
    assert mae(est.angles, rec.angles[test]) < 5.0 * DEG
    ridge = RidgeGloveModel.default()
    assert isinstance(ridge, RidgeGloveModel) and ridge.n_sensors == 44
    assert mae(ridge.predict(rec.readings[test]).angles, rec.angles[test]) < 10.0 * DEG


def test_the_normalised_models_read_a_wear_normalised_from_its_own_readings(model, wear):
    rec, _, test = wear
    truth = rec.angles[test]
    raw_error = mae(model.predict(rec.readings[test]).angles, truth)
    for shipped in (GloveModel.default(normalised=True), RidgeGloveModel.default(normalised=True)):
        assert shipped.wear_normalised and shipped.sensor_response() is not None and shipped.n_sensors == 44
        with pytest.raises(GloveModelError, match="per-wear normalised"):
            shipped.predict(rec.readings[test])  # raw pF are refused, not read as normalised ones
        population = shipped.population_normalisation()
        first_minute = rec.readings[rec.t < 60.0]  # no labels: the wear's readings alone
        norm = WearNormalisation.from_readings(first_minute, expected_range_pf=population.range_pf, previous=population)
        assert not norm.kept_previous
        est = shipped.for_wear(norm).predict(rec.readings[test])
        assert np.all((est.confidence >= 0) & (est.confidence <= 1)) and est.bad_sensors == ()
        # Normalised per wear, no label seen, it reads this unseen user better than the raw layout model does.
        assert mae(est.angles, truth) < raw_error


@pytest.mark.slow
def test_calibration_beats_uncalibrated_and_nears_the_oracle(model, wear, calibrated):
    rec, labels, test = wear
    cal, report = calibrated
    assert report.adopted is not None and report.accepted > 0.9 * len(labels.frames)
    assert report.heldout_error <= report.heldout_error_before
    truth = rec.angles[test]
    before = mae(model.predict(rec.readings[test]).angles, truth)
    after = mae(cal.predict(rec.readings[test]).angles, truth)
    # Oracle: the same calibration fed the true angles of 2 minutes of the same wearing (not the test frames).
    rows = np.flatnonzero(rec.window(*ORACLE_S))[::2]
    oracle = GloveCalibrator(model, CalibrationSettings(forgetting=1.0, affine_prior=1.0, head_prior=10.0))
    oracle.update(rec.readings[rows], rec.angles[rows], refit=True)
    best = mae(oracle.predict(rec.readings[test]).angles, truth)
    assert after < 0.75 * before
    assert after < 1.5 * best
    # The labels covered the flexions' typical ranges at least in part.
    assert report.coverage.shape == (20,) and np.all(report.coverage >= 0) and report.coverage.mean() > 0.3


@pytest.mark.slow
def test_outlier_labels_are_rejected_and_do_not_spoil_calibration(model, wear, calibrated):
    rec, labels, test = wear
    rng = np.random.default_rng(5)
    bad = rng.random(len(labels.frames)) < 0.2
    lo, hi = cv.DOF_LOWER[cv.ARTICULATION], cv.DOF_UPPER[cv.ARTICULATION]
    angles = labels.angles.copy()
    angles[bad] = rng.uniform(lo, hi, (bad.sum(), 20))
    cal = GloveCalibrator(model)
    report = cal.update(rec.readings[labels.frames], angles, labels.confidence)
    assert report.outliers >= 0.8 * bad.sum()
    assert report.accepted >= 0.9 * (~bad).sum()
    truth = rec.angles[test]
    clean = mae(calibrated[0].predict(rec.readings[test]).angles, truth)
    assert mae(cal.predict(rec.readings[test]).angles, truth) < clean + 0.3 * DEG


@pytest.mark.slow
def test_heldout_guard_refuses_a_harmful_update(model, wear):
    rec, labels, test = wear
    no_rejection = CalibrationSettings(outlier_k=1e6, huber_k=1e6)
    cal = GloveCalibrator(model, no_rejection)
    first = cal.update(rec.readings[labels.frames], labels.angles, labels.confidence)
    assert first.adopted is not None
    before = cal.predict(rec.readings[test]).angles
    # Deliberately wrong labels: every flexion 25 degrees more bent than it is.
    wrong = rec.window(CAL_S[1], CAL_S[1] + 12.0) & (np.arange(len(rec.t)) % 2 == 0)
    angles = rec.angles[wrong] + np.where(np.char.endswith(np.array(cv.ARTICULATION_NAMES), "flexion"), 25 * DEG, 0.0)
    report = cal.update(rec.readings[wrong], angles, refit=True)
    assert report.refitted and report.adopted is None
    assert report.heldout_error <= report.heldout_error_before
    np.testing.assert_array_equal(cal.predict(rec.readings[test]).angles, before)


def test_calibration_round_trips_through_its_file(model, wear, calibrated, tmp_path):
    rec, _, test = wear
    cal = calibrated[0]
    path = cal.save(tmp_path / "user7.json")
    back = GloveCalibrator.load(path, model)
    a, b = cal.predict(rec.readings[test]), back.predict(rec.readings[test])
    np.testing.assert_array_equal(a.angles, b.angles)
    np.testing.assert_array_equal(a.confidence, b.confidence)
    np.testing.assert_array_equal(cal.coverage(), back.coverage())
    with pytest.raises(CalibrationError, match="no such"):
        GloveCalibrator.load(tmp_path / "absent.json", model)
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="not a JSON"):
        GloveCalibrator.load(tmp_path / "broken.json", model)
    with pytest.raises(CalibrationError, match="another glove model"):
        GloveCalibrator.load(path, RidgeGloveModel.default())
    d = json.loads(path.read_text())
    d["gain"] = d["gain"][:-1]
    with pytest.raises(CalibrationError, match="gain"):
        GloveCalibrator.from_dict(d, model)


def test_model_files_fail_clearly(model, tmp_path):
    with pytest.raises(GloveModelError, match="no such"):
        load_glove_model(tmp_path / "absent.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(GloveModelError, match="not a readable"):
        load_glove_model(tmp_path / "junk.npz")
    path = model.save(tmp_path / "copy.npz")
    with pytest.raises(GloveModelError, match="44 sensors, the glove has 25"):
        load_glove_model(path, n_sensors=25)
    with pytest.raises(GloveModelError, match=r"readings \(n, 44\)"):
        model.predict(np.zeros((3, 25)))
    copy = load_glove_model(path, n_sensors=44)
    x = model.input_mean[None] + np.zeros((2, 44))
    np.testing.assert_allclose(copy.predict(x).angles, model.predict(x).angles)


@pytest.mark.slow
def test_faulty_sensors_are_named_and_lower_the_confidence_of_their_dofs(model, wear, calibrated):
    rec, _, test = wear
    x = rec.readings[test].astype(float)
    layout = SensorLayout.default()
    faults = {"index_pip": np.nan, "ring_mcp": 0.0, "thumb_ip": 250.0}  # NaN, dead, saturated
    broken = x.copy()
    for name, value in faults.items():
        broken[:, layout.index[name]] = value
    for predictor in (model, calibrated[0]):
        clean, est = predictor.predict(x), predictor.predict(broken)
        assert set(est.bad_sensors) == set(faults)
        assert est.faults == {"index_pip": "missing", "ring_mcp": "dead", "thumb_ip": "saturated"}
        assert np.all(np.isfinite(est.angles)) and np.all(np.isfinite(est.confidence))
        assert not est.sensor_ok[:, layout.index["index_pip"]].any()
        truth = rec.angles[test]
        assert mae(est.angles, truth) < mae(clean.angles, truth) + 2.0 * DEG  # imputed or masked, not garbage
    for name, value in faults.items():  # one fault at a time: its own DOF loses the most confidence
        fed = int(np.argmax(layout.weights[layout.index[name]]))  # the DOF the sensor mainly measures
        one = x.copy()
        one[:, layout.index[name]] = value
        for predictor in (model, calibrated[0]):
            drop = predictor.predict(x).confidence.mean(axis=0) - predictor.predict(one).confidence.mean(axis=0)
            assert drop[fed] > 0.02 and int(np.argmax(drop)) == fed, (name, np.round(drop, 3))
    # A frame with nothing usable still gives an answer, no surer than the angles' own spread;
    # calibration keeps running on faulty readings.
    nothing = model.predict(np.full((1, 44), np.nan))
    assert len(nothing.bad_sensors) == 44 and np.all(np.isfinite(nothing.angles))
    assert np.all(nothing.sigma[0] >= np.sqrt(model.prior_var) - 1e-12) and nothing.confidence.mean() < 0.3
    report = GloveCalibrator(model).update(broken[:60], rec.angles[test][:60])
    assert set(report.bad_sensors) == set(faults)


def test_confidence_ranks_errors(model, wear, calibrated):
    rec, _, test = wear
    for predictor in (model, calibrated[0]):
        est = predictor.predict(rec.readings[test])
        err = np.abs(est.angles - rec.angles[test])
        rho = spearmanr(est.confidence.ravel(), err.ravel()).statistic
        assert rho < -0.1


@pytest.mark.slow
def test_streaming_updates_refit_as_labels_arrive(model, wear):
    rec, labels, test = wear
    cal = GloveCalibrator(model, CalibrationSettings(refit_every=150))
    n = 600  # 20 s of depth frames, 15 at a time (half a second at 30 Hz)
    reports = [
        cal.update(rec.readings[labels.frames[i : i + 15]], labels.angles[i : i + 15], labels.confidence[i : i + 15])
        for i in range(0, n, 15)
    ]
    assert sum(r.refitted for r in reports) >= 3 and cal.calibrated
    assert reports[-1].train_frames + reports[-1].heldout_frames == sum(r.accepted for r in reports)
    assert np.all(np.diff([r.coverage.mean() for r in reports]) >= 0)
    errors = [r.heldout_error for r in reports if r.adopted]
    assert all(e <= r.heldout_error_before for r in reports if r.adopted for e in [r.heldout_error])
    assert errors
    truth = rec.angles[test]
    assert mae(cal.predict(rec.readings[test]).angles, truth) < mae(model.predict(rec.readings[test]).angles, truth)


@pytest.mark.slow
def test_a_refit_run_elsewhere_and_adopted_later_is_the_refit_done_in_place(model, wear):
    rec, labels, test = wear
    k = slice(0, 300)
    frames = (rec.readings[labels.frames[k]], labels.angles[k], labels.confidence[k])
    in_place = GloveCalibrator(model)
    assert in_place.update(*frames).adopted
    later = GloveCalibrator(model)
    assert not later.update(*frames, refit=False).refitted and later.refit_due
    job = later.refit_later()
    assert not later.refit_due  # the frames are taken: the next refit waits for new ones
    # Frames arriving meanwhile neither reach the job nor change the mapping in use.
    later.update(rec.readings[labels.frames[300:330]], labels.angles[300:330], labels.confidence[300:330], refit=False)
    assert not later.calibrated
    refit = pickle.loads(pickle.dumps(run_refit(pickle.loads(pickle.dumps(job)))))  # as in another process
    assert not later.calibrated  # nothing changes until adopted
    assert later.adopt(refit) == "affine" and later.calibrated
    np.testing.assert_array_equal(later.gain, in_place.gain)
    np.testing.assert_array_equal(later.offset, in_place.offset)
    np.testing.assert_array_equal(later.predict(rec.readings[test]).angles, in_place.predict(rec.readings[test]).angles)


@pytest.mark.slow
def test_calibration_is_generic_in_sensors_and_outputs():
    """A ridge model of another glove (25 sensors, 21 outputs) calibrates to a new wearing."""
    rng = np.random.default_rng(3)
    s, d = 25, 21
    mix = rng.normal(0.0, 1.0, (d, s)) / np.sqrt(d)

    def glove(angles, gain, offset):
        x = angles @ mix
        return 50.0 + 10.0 * gain * (x + 0.1 * x * x) + offset + rng.normal(0.0, 0.05, x.shape)

    def wearing(n):
        return np.exp(rng.normal(0.0, 0.15, s)), rng.normal(0.0, 1.0, s), rng.uniform(-0.5, 1.2, (n, d))

    xs, ys = [], []
    for _ in range(30):  # training wearings
        g, o, y = wearing(400)
        xs.append(glove(y, g, o))
        ys.append(y)
    groups = np.repeat(np.arange(30), 400)
    for ridge in (
        fit_ridge_model(np.concatenate(xs), np.concatenate(ys)),
        fit_ridge_model(np.concatenate(xs), np.concatenate(ys), groups=groups),
    ):
        assert ridge.n_sensors == s and ridge.n_outputs == d
        g, o, y = wearing(1500)
        x = glove(y, g, o)
        cal = GloveCalibrator(ridge)
        report = cal.update(x[:900], y[:900] + rng.normal(0.0, 0.05, (900, d)))
        assert report.adopted and report.coverage.shape == (d,)
        assert mae(cal.predict(x[900:]).angles, y[900:]) < 0.5 * mae(ridge.predict(x[900:]).angles, y[900:])


def test_cli_registers_the_glove_commands():
    parser = argparse.ArgumentParser()
    add_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["train-glove", "-o", "m.npz", "--users", "3", "--minutes", "0.5", "--seed", "4"])
    assert (args.output, args.users, args.minutes, args.seed) == ("m.npz", 3, 0.5, 4)
    args = parser.parse_args(["evaluate-glove", "--users", "2"])
    assert args.users == 2 and callable(args.run)


@pytest.mark.slow  # six short simulated wears, each calibrated three ways
def test_the_glove_evaluation_reads_either_family_of_shipped_models():
    from handfusion.sensors.glove.evaluation import EvaluationConfig, evaluate_calibration

    config = EvaluationConfig(
        users=(0, 1),
        calibration_s=20.0,
        test_window_s=(40.0, 60.0),
        oracle_windows_s=((0.0, 40.0), (60.0, 80.0)),
        curve_s=(0.0, 20.0),
    )
    models = {"raw": GloveModel.default(), "normalised": GloveModel.default(normalised=True)}
    result = evaluate_calibration(models, config)
    raw, normalised = result.models
    assert (raw.name, normalised.name) == ("raw", "normalised") and normalised.frames_per_s > 0
    # Normalised from the first 20 s of readings, no label, it reads these unseen users better than the raw model does.
    assert normalised.uncalibrated.mean() < raw.uncalibrated.mean()
    assert np.all(np.isfinite(normalised.calibrated)) and np.all(np.isfinite(normalised.oracle))


@pytest.mark.slow  # two short simulated wears, each calibrated three ways
def test_evaluate_glove_reads_the_shipped_models_of_the_readings_asked_for_or_those_given():
    from handfusion.sensors.glove.evaluation import EvaluationConfig, evaluate_calibration, evaluate_glove_models

    config = EvaluationConfig(
        users=(0,),
        calibration_s=20.0,
        test_window_s=(40.0, 60.0),
        oracle_windows_s=((0.0, 40.0), (60.0, 80.0)),
        curve_s=(0.0, 20.0),
    )
    shipped = evaluate_glove_models(config, normalised=True, drift_tracking=False)
    assert [m.name for m in shipped.models] == ["ridge", "layout"]
    alone = evaluate_calibration({"layout": GloveModel.default(normalised=True)}, config, drift=None).models[0]
    np.testing.assert_allclose(shipped.models[1].calibrated, alone.calibrated)
    given = evaluate_glove_models(config, layout=GloveModel.default(), drift_tracking=False)
    raw = evaluate_calibration({"layout": GloveModel.default()}, config, drift=None).models[0]
    np.testing.assert_allclose(given.models[1].uncalibrated, raw.uncalibrated)
    assert not np.allclose(given.models[1].uncalibrated, alone.uncalibrated)  # raw and normalised readings differ
