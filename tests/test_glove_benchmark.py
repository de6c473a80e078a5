import json

import numpy as np
import pytest

from handfusion.cli import main
from handfusion.eval.glove_benchmark import WindowMotion, channel_scores, evaluate_hand
from handfusion.io.smarttextile import TextileRecording, load_dataset

from conftest import shared_data


def test_channel_scores_against_hand_computed_values():
    truth = np.array([[0.0, 1.0], [1.0, 3.0], [2.0, 5.0]])
    pred = truth + [[0.1, 0.0], [-0.1, 0.0], [0.1, 0.0]]
    s = channel_scores(pred, truth)
    assert s["rmse_per_channel"] == pytest.approx([0.1, 0.0])
    assert s["r2_per_channel"] == pytest.approx([1 - 0.03 / 2.0, 1.0])
    assert s["rmse"] == pytest.approx(np.sqrt(0.03 / 6))


def _ramp(t, joints):
    n = len(t)
    return TextileRecording("ramp.csv", "ramp", "right", 1, t, np.zeros((n, 2)), np.zeros((n, 4)), joints, np.zeros((n, 4)))


def test_the_window_motion_of_a_ramp_against_its_percentiles_worked_by_hand():
    # Joint channels a t + b over 50 s; the first 20 s: p2 0.4 s, p98 19.6 s (the whole: 1 and 49 s).  Read
    # back through the whole's: 25 a + b + 48 a (t - 10) / 19.2 = 2.5 a t + b, an error of 1.5 a t
    # (rms 1.5 a 50 / sqrt 3); the window's range 19.2 / 48 = 0.4, alone (t - 25) a (1 / 0.4 - 1).
    t = np.arange(0.0, 50.0, 0.001)
    gains = np.array([1.0, 3.0])
    rec = _ramp(t, t[:, None] * gains + [0.0, 7.0])
    w = WindowMotion.of(rec, 20.0)
    scale = np.sqrt(np.mean(gains**2))
    assert w.common_range == pytest.approx(0.4, rel=1e-4)
    assert w.error == pytest.approx(1.5 * scale * 50.0 / np.sqrt(3.0), rel=1e-4)
    assert w.common_error == pytest.approx(1.5 * scale * 50.0 / np.sqrt(12.0), rel=1e-4)
    assert w.joint_sd == pytest.approx(scale * 50.0 / np.sqrt(12.0), rel=1e-4)
    whole = WindowMotion.of(rec, 60.0)  # the window is the whole recording: nothing to lose
    assert (whole.error, whole.common_range, whole.common_error) == pytest.approx((0.0, 1.0, 0.0), abs=1e-9)
    with pytest.raises(ValueError, match="ramp.csv"):
        WindowMotion.of(rec, 0.0)
    still = WindowMotion.of(_ramp(t, np.maximum(t - 30.0, 0.0)[:, None]), 20.0)  # no motion in the window
    assert np.isnan([still.error, still.joint_sd, still.common_range, still.common_error]).all()


@pytest.fixture(scope="module")
def dataset():
    return load_dataset(shared_data("smarttextileglove"))


@pytest.mark.slow
@pytest.mark.parametrize("subject,hand", [("subject1", "right"), ("subject2", "left")])
def test_calibration_reaches_the_within_subject_oracle_on_real_gloves(dataset, subject, hand):
    result = evaluate_hand(dataset, subject, hand, calibration_s=20.0)
    s = result.scores
    assert 300 < result.calibration_frames < 450  # ~18 Hz for 20 s
    # Normalised without labels, then each sensor's gain and offset from 20 s of labels.
    assert s["normalised"]["rmse"] < 0.8 * s["uncalibrated"]["rmse"]
    assert s["calibrated"]["rmse"] < 0.5 * s["normalised"]["rmse"]
    assert s["calibrated"]["rmse"] <= 1.3 * s["oracle"]["rmse"]
    assert s["calibrated"]["r2"] > s["uncalibrated"]["r2"]


@pytest.mark.slow
def test_a_window_at_rest_falls_back_to_the_raw_model(dataset):
    # The first 2 s: the hand barely moves, too little to normalise on.
    result = evaluate_hand(dataset, "subject1", "right", calibration_s=2.0)
    s = result.scores
    assert s["normalised"]["rmse"] == s["uncalibrated"]["rmse"]
    assert s["calibrated"]["rmse"] <= 1.05 * s["uncalibrated"]["rmse"]


def test_cli_rejects_a_missing_folder(tmp_path, capsys):
    assert main(["benchmark-glove", str(tmp_path / "none")]) == 2
    assert "no such directory" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_writes_the_json_layout(tmp_path, capsys):
    out = tmp_path / "glove.json"
    assert main(["benchmark-glove", str(shared_data("smarttextileglove")), "--curve", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for subject in ("subject1", "subject2", "subject3"):
        for hand in ("right", "left"):
            entry = data["subjects"][subject][hand]
            for method in ("uncalibrated", "normalised", "calibrated", "oracle"):
                assert set(entry[method]) >= {"rmse", "r2"}
            assert entry["calibrated"]["rmse"] < entry["uncalibrated"]["rmse"]
            assert set(entry["curve"]) == {"2", "5", "10", "20", "40"}
            assert entry["curve"]["40"]["rmse"] <= entry["curve"]["10"]["rmse"]


@pytest.mark.slow
def test_a_second_training_subject_does_not_make_calibration_worse(dataset):
    # Leave one out with one training subject, then with both others (all three subjects there are).
    two = evaluate_hand(dataset, "subject1", "right", calibration_s=20.0).scores["calibrated"]["rmse"]
    one = [
        evaluate_hand({"subject1": dataset["subject1"], other: dataset[other]}, "subject1", "right", 20.0).scores["calibrated"][
            "rmse"
        ]
        for other in ("subject2", "subject3")
    ]
    assert two <= 1.05 * max(one)


@pytest.mark.slow
def test_labels_biased_on_one_joint_are_left_out(dataset):
    from handfusion.eval.glove_benchmark import _SETTINGS, _fit_normalised, _rows
    from handfusion.sensors.glove.calibration import calibrate_wear

    own = dataset["subject1"]["right"]
    base = _fit_normalised([r for s in ("subject2", "subject3") for r in dataset[s]["right"]])
    first = own[0]
    early = first.complete_rows() & (first.time_s < 20.0)
    x, y = first.sensors[early], first.joints[early]
    biased = y.copy()
    span = base.output_range[:, 1] - base.output_range[:, 0]
    biased[:, 2] += 0.6 * span[2]  # a systematic error on one channel (a camera misjudging one joint)
    clean = calibrate_wear(base, x, y, settings=_SETTINGS)
    wrong = calibrate_wear(base, x, biased, settings=_SETTINGS)
    assert clean.disagreeing == () and wrong.disagreeing == (base.output_names[2],)
    xs, truth = _rows(own[1:])
    err = np.sqrt(np.mean((wrong.calibrator.predict(xs).angles - truth) ** 2, axis=0))
    err_label_free = np.sqrt(np.mean((wrong.label_free.predict(xs).angles - truth) ** 2, axis=0))
    assert err[2] < 1.5 * err_label_free[2]  # the bias did not enter the channel
    assert np.sqrt(np.mean(err**2)) < 0.5 * np.sqrt(np.mean(err_label_free**2))  # the other labels still calibrate


@pytest.mark.slow
def test_the_simulated_glove_fitted_to_the_real_one_ranks_the_methods_alike():
    from handfusion.eval.glove_benchmark import simulated_dataset

    dataset = simulated_dataset(subjects=3, recordings=3, seconds=40.0)
    assert set(dataset) == {"simulated1", "simulated2", "simulated3"}
    s = evaluate_hand(dataset, "simulated1", "right", calibration_s=20.0).scores
    rmse = {m: s[m]["rmse"] for m in s}
    assert rmse["calibrated"] < rmse["normalised"] < rmse["uncalibrated"]
    assert rmse["calibrated"] < 1.3 * rmse["oracle"]
    # As on the real hands (README, "Real glove"): the raw calibration within 1.8-3.4 times the oracle.
    assert rmse["raw calibrated"] < 3.5 * rmse["oracle"]


def test_cli_needs_a_folder_or_the_simulated_glove(capsys):
    assert main(["benchmark-glove"]) == 2
    assert "DATA_DIR or --simulated" in capsys.readouterr().err


@pytest.mark.slow
def test_five_seconds_of_labels_reach_twice_the_oracle(dataset):
    # Five seconds of recording 1 cover only part of the motion: the normalisation fitted to the labels
    # through the training wears' sensor response does not need the rest.
    result = evaluate_hand(dataset, "subject3", "left", calibration_s=20.0, curve_s=(5.0,))
    oracle = result.scores["oracle"]["rmse"]
    assert result.curve[5.0]["rmse"] <= 2.0 * oracle
    assert result.scores["calibrated"]["rmse"] <= 1.3 * oracle


@pytest.mark.slow
def test_a_sensor_stuck_in_the_calibration_window_is_left_out_on_a_real_glove(dataset):
    from handfusion.eval.glove_benchmark import _SETTINGS, _fit_normalised, _rows
    from handfusion.sensors.glove.calibration import calibrate_wear

    own = dataset["subject2"]["right"]
    base = _fit_normalised([r for s in ("subject1", "subject3") for r in dataset[s]["right"]])
    first = own[0]
    early = first.complete_rows() & (first.time_s < 5.0)
    x, y = first.sensors[early], first.joints[early]
    xs, truth = _rows(own[1:])
    clean = calibrate_wear(base, x, y, settings=_SETTINGS)
    bad = x.copy()
    bad[:, 6] = 0.0  # sensor 7 disconnected for the whole window
    bad[:, 11] = bad[0, 11]  # sensor 12 stuck
    wear = calibrate_wear(base, bad, y, settings=_SETTINGS)
    assert wear.normalisation.faults == {6: "disconnected", 11: "stuck"}
    assert "Sensor7 disconnected" in wear.normalisation.describe(base.sensor_names)
    # The other sensors keep their normalisation, and the model leaves the two out.
    others = np.setdiff1d(np.arange(25), [6, 11])
    np.testing.assert_allclose(wear.normalisation.range_pf[others], clean.normalisation.range_pf[others], rtol=0.05)
    later = xs.copy()
    later[:, 6], later[:, 11] = 0.0, x[0, 11]  # still faulty after the window
    est = wear.calibrator.predict(later)
    assert set(est.bad_sensors) == {"Sensor7", "Sensor12"}

    def rmse(p):
        return float(np.sqrt(np.mean((p - truth) ** 2)))

    assert rmse(est.angles) < 2.0 * rmse(clean.calibrator.predict(xs).angles)
    assert rmse(est.angles) < 0.5 * rmse(base.for_wear(base.population_normalisation()).predict(later).angles)


@pytest.mark.slow
def test_any_five_seconds_calibrate_alike(dataset):
    # 20-25 s of subject 3's right hand: the label-free model disagrees with one channel's (true)
    # labels there; leaving that channel out of the fit would mis-normalise the sensors it shares.
    from handfusion.eval.glove_benchmark import _SETTINGS, _fit_normalised, _rows
    from handfusion.sensors.glove.calibration import calibrate_wear

    own = dataset["subject3"]["right"]
    base = _fit_normalised([r for s in ("subject1", "subject2") for r in dataset[s]["right"]])
    first = own[0]
    xs, truth = _rows(own[1:])
    errors = []
    for start, stop in ((0.0, 20.0), (20.0, 25.0), (35.0, 40.0)):
        window = first.complete_rows() & (first.time_s >= start) & (first.time_s < stop)
        wear = calibrate_wear(base, first.sensors[window], first.joints[window], settings=_SETTINGS)
        errors.append(float(np.sqrt(np.mean((wear.calibrator.predict(xs).angles - truth) ** 2))))
    assert max(errors[1:]) <= 1.2 * errors[0]


@pytest.mark.slow
def test_a_biased_channel_costs_little_after_five_seconds(dataset):
    # After 5 s the label-free model is far off: a channel left out must be refitted from the glove
    # calibrated on the other channels, not taken from it.
    from handfusion.eval.glove_benchmark import _SETTINGS, _fit_normalised, _rows
    from handfusion.sensors.glove.calibration import calibrate_wear

    own = dataset["subject3"]["left"]
    base = _fit_normalised([r for s in ("subject1", "subject2") for r in dataset[s]["left"]])
    first = own[0]
    early = first.complete_rows() & (first.time_s < 5.0)
    x, y = first.sensors[early], first.joints[early]
    xs, truth = _rows(own[1:])
    biased = y.copy()
    biased[:, 9] += 0.6 * (base.output_range[9, 1] - base.output_range[9, 0])
    clean, wrong = calibrate_wear(base, x, y, settings=_SETTINGS), calibrate_wear(base, x, biased, settings=_SETTINGS)
    assert wrong.disagreeing == (base.output_names[9],)

    def rmse(wear):
        return float(np.sqrt(np.mean((wear.calibrator.predict(xs).angles - truth) ** 2)))

    assert rmse(wrong) < 1.2 * rmse(clean)
    assert rmse(wrong) < 0.2 * float(np.sqrt(np.mean((wrong.label_free.predict(xs).angles - truth) ** 2)))


@pytest.mark.slow  # five calibrations of three simulated subjects
def test_the_pool_sizes_are_the_leave_out_runs_averaged():
    from handfusion.eval.glove_benchmark import format_results, simulated_dataset

    dataset = simulated_dataset(subjects=3, recordings=3, seconds=40.0)
    result = evaluate_hand(dataset, "simulated1", "right", calibration_s=20.0, pools=True)
    alone = [
        evaluate_hand({"simulated1": dataset["simulated1"], o: dataset[o]}, "simulated1", "right", 20.0).scores["calibrated"][
            "rmse"
        ]
        for o in ("simulated2", "simulated3")
    ]
    assert result.pools == pytest.approx({1: np.mean(alone), 2: result.scores["calibrated"]["rmse"]}, rel=1e-12)
    assert "by the number of other subjects trained on" in format_results([result], 20.0)
    assert result.to_json()["calibrated_rmse_by_training_subjects"]["1"] == result.pools[1]
