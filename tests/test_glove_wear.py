"""The glove's wears in the tracker: a re-donning told from the readings alone, and a wear's
normalisation fitted to labels through the model's sensor response (handfusion.fusion.glove_wear)."""

import dataclasses

import numpy as np
import pytest

from handfusion.fusion.glove_wear import LabelFitSettings, LabelWearFit, RedonDetector
from handfusion.fusion.options import CalibrationOptions, TrackerOptions
from handfusion.fusion.tracker import Tracker
from handfusion.sensors.glove.calibration import CalibrationSettings
from handfusion.sensors.glove.data import GLOVE_HZ, simulate_wear
from handfusion.sensors.glove.normalisation import WearNormalisation
from handfusion.sensors.glove.wear_calibration import fit_wear_to_labels
from handfusion.sim.glove import GloveWear

SECONDS = 40.0


@pytest.fixture(scope="module")
def two_wears():
    """One user, the glove worn for 40 s, taken off and put on again (a fresh wear), 40 s more."""
    first = simulate_wear(2, SECONDS, np.random.default_rng(21))
    second = simulate_wear(2, SECONDS, np.random.default_rng(22))
    return first, second


def _detect(readings, chunks):
    detector = RedonDetector(readings.shape[1])
    found, k = [], 0
    for n in chunks:
        found += detector.push(readings[k : k + n])
        k += n
    return detector, found


def test_a_re_donning_is_found_where_the_wear_changed_and_nowhere_else(two_wears):
    first, second = two_wears
    x = np.concatenate([first.readings, second.readings])
    boundary = len(first.readings)
    detector, found = _detect(x, [60] * (len(x) // 60 + 1))
    assert detector.wear == 1 and len(found) == 1
    assert abs(found[0] - boundary) <= 2 * GLOVE_HZ  # the new wear begins within 2 s of where it did
    # The same readings in packets of any size: the same verdict.
    sizes = np.random.default_rng(5).integers(1, 200, len(x))
    assert _detect(x, sizes)[1] == found
    # One long wear (drift and warm-up included): no re-donning.
    single = simulate_wear(2, 2 * SECONDS, np.random.default_rng(23)).readings
    assert _detect(single, [60] * (len(single) // 60 + 1))[1] == []


def test_a_stuck_or_missing_sensor_does_not_hide_a_re_donning_nor_make_one(two_wears):
    first, second = two_wears
    x = np.concatenate([first.readings, second.readings]).astype(float)
    boundary = len(first.readings)
    x[:, 3] = 250.0  # stuck through both wears
    x[::7, 10] = np.nan  # a sensor that drops readings
    detector, found = _detect(x, [60] * (len(x) // 60 + 1))
    assert len(found) == 1 and abs(found[0] - boundary) <= 2 * GLOVE_HZ
    # The stuck sensor took no part in the cross-sensor model.
    single = first.readings.astype(float)
    single[:, 3] = 250.0
    d = RedonDetector(single.shape[1])
    d.push(single)
    assert d._model is not None and not d._model[2][3] and d._model[2].sum() == single.shape[1] - 1


@pytest.fixture(scope="module")
def model(wear_normalised_ridge):
    return wear_normalised_ridge


def _same_motion_two_wears(seconds, seed=31, scale=None):
    """One motion read through a wear and through that wear with its gains changed (the true ratio)."""
    rng = np.random.default_rng(seed)
    wear = GloveWear.sample(rng, n_sensors=44)
    ratio = np.exp(rng.normal(0.0, 0.25, 44)) if scale is None else scale
    other = dataclasses.replace(wear, gain=wear.gain * ratio)
    a = simulate_wear(4, seconds, np.random.default_rng(seed + 1), wear=wear)
    b = simulate_wear(4, seconds, np.random.default_rng(seed + 1), wear=other)
    return a, b, ratio


def _rmse(model, norm, x, y):
    return float(np.sqrt(np.mean((model.for_wear(norm).predict(x).angles - y) ** 2)))


@pytest.mark.slow  # a normalised model on 12 simulated users, or a tracked session
def test_the_label_fit_follows_the_true_wear_gains_from_a_few_seconds(model):
    a, b, ratio = _same_motion_two_wears(8.0)
    population = model.population_normalisation()
    fits = []
    for rec in (a, b):
        norm, agree = fit_wear_to_labels(model, rec.readings, rec.angles, None, population)
        assert norm is not None and agree.all()
        fits.append(norm)
    # The fitted ranges of the two wears stand in the ratio of the true strain gains (the same motion
    # through both): the fit explains most of each sensor's gain change.
    measured = np.log(fits[1].range_pf / fits[0].range_pf)
    truth = np.log(ratio)
    assert np.corrcoef(measured, truth)[0, 1] > 0.8
    assert np.median(np.abs(measured - truth)) < 0.5 * np.median(np.abs(truth))
    # And the model read through the fit beats it read through the readings-only normalisation of
    # the same 8 s, on the rest of that wear.
    later = simulate_wear(4, 30.0, np.random.default_rng(32), wear=dataclasses.replace(b.wear))
    free = WearNormalisation.from_readings(b.readings, expected_range_pf=population.range_pf)
    assert _rmse(model, fits[1], later.readings, later.angles) < 0.8 * _rmse(model, free, later.readings, later.angles)


@pytest.mark.slow  # a normalised model on 12 simulated users, or a tracked session
def test_the_label_fit_is_used_only_where_it_beats_the_readings_and_a_new_wear_starts_from_it(model):
    a, b, _ = _same_motion_two_wears(10.0, seed=41)
    population = model.population_normalisation()
    fit = LabelWearFit(model, LabelFitSettings(min_labels=300, every=300))
    fit.add(a.readings[::2], a.angles[::2], np.ones((len(a.angles[::2]), a.angles.shape[1])))
    assert fit.due()
    norm, note = fit.fit(population, CalibrationSettings())
    assert norm is not None and "fitted to the camera's labels" in note
    assert fit.in_use(population) is not population
    # Biased labels (every output off by 0.6 of its range): refused, the readings alone kept.
    biased = LabelWearFit(model, LabelFitSettings(min_labels=300, every=300))
    span = model.output_range[:, 1] - model.output_range[:, 0]
    biased.add(a.readings[::2], a.angles[::2] + 0.6 * span, np.ones((len(a.angles[::2]), a.angles.shape[1])))
    got, _ = biased.fit(population, CalibrationSettings())
    assert got is None and biased.in_use(population) is population
    # A re-donning: the labels go, the last wear's fit is the next wear's prior.
    fitted = fit.fitted
    fit.new_wear()
    assert fit.fitted is None and not fit.due() and fit.in_use(population) is population
    np.testing.assert_allclose(fit.prior.range_pf, fitted.range_pf)


@pytest.mark.slow  # a normalised model on 12 simulated users, or a tracked session
def test_a_stuck_or_saturated_sensor_in_the_label_window_is_named_and_left_out(model):
    a, _, _ = _same_motion_two_wears(8.0, seed=51)
    population = model.population_normalisation()
    clean, _ = fit_wear_to_labels(model, a.readings, a.angles, None, population)
    x = a.readings.astype(float)
    x[:, 5] = 300.0  # stuck
    top = np.percentile(x[:, 12], 60)
    x[:, 12] = np.minimum(x[:, 12], top)  # saturated at the converter's top
    norm, _ = fit_wear_to_labels(model, x, a.angles, None, population)
    assert norm.faults.get(5) == "stuck" and norm.faults.get(12) == "saturated"
    assert not norm.usable[5] and not norm.usable[12]
    others = np.setdiff1d(np.arange(44), [5, 12])
    # The other sensors' offsets are not poisoned (within a tenth of their range of the clean fit).
    shift = np.abs(norm.midrange_pf[others] - clean.midrange_pf[others]) / clean.range_pf[others]
    assert np.median(shift) < 0.1


@pytest.mark.slow  # a normalised model on 12 simulated users, or a tracked session
def test_too_little_motion_keeps_the_previous_normalisation(model):
    rec = simulate_wear(4, 8.0, np.random.default_rng(61))
    population = model.population_normalisation()
    still = np.repeat(rec.readings[:1], len(rec.readings), axis=0) + np.random.default_rng(1).normal(0, 0.05, rec.readings.shape)
    angles = np.repeat(rec.angles[:1], len(rec.angles), axis=0)
    norm, _ = fit_wear_to_labels(model, still, angles, None, population)
    assert norm is None
    fit = LabelWearFit(model, LabelFitSettings(min_labels=100, every=100))
    fit.add(still[::2], angles[::2], np.ones((len(angles[::2]), angles.shape[1])))
    got, note = fit.fit(population, CalibrationSettings())
    assert got is None and note == "" and fit.in_use(population) is population


@pytest.mark.slow  # a normalised model on 12 simulated users, or a tracked session
def test_the_tracker_starts_a_new_wear_and_is_unchanged_where_there_is_none(two_wears):
    first, second = two_wears
    options = TrackerOptions(calibration=CalibrationOptions(background=False))

    def run(readings, redon=True):
        tracker = Tracker(
            options=dataclasses.replace(options, calibration=dataclasses.replace(options.calibration, glove_redon=redon))
        )
        poses = []
        for k in range(0, len(readings), 30):  # 0.5 s packets of 60 Hz samples
            for j, r in enumerate(readings[k : k + 30]):
                poses += tracker.push_glove((k + j) / GLOVE_HZ, r)
        return tracker, np.array([p.dofs for p in poses])

    tracker, _ = run(np.concatenate([first.readings, second.readings]))
    assert tracker.glove_wear.detector.wear == 1
    assert any("glove re-donned (wear 2)" in line for line in tracker.issues)
    assert len(tracker.self_calibration.calibrator._train) == 0
    # One wear: the detector never fires, and the poses are those of a tracker without it.
    on, off = run(first.readings), run(first.readings, redon=False)
    assert on[0].glove_wear.detector.wear == 0 and (off[0].glove_wear is None or off[0].glove_wear.detector is None)
    np.testing.assert_array_equal(on[1], off[1])


def test_evaluate_scores_the_periods_after_a_re_donning_apart():
    from handfusion import conventions as cv
    from handfusion.eval.sessions import SessionResult, format_summary, summarise
    from handfusion.fusion.poses import METHODS, FusedTrack

    n = 120
    t = np.arange(n) / 60.0
    rng = np.random.default_rng(0)
    truth_d, truth_j = rng.normal(size=(n, cv.N_DOF)), rng.normal(size=(n, 21, 3)) * 50
    err = np.where(t[:, None] >= 1.0, 0.2, 0.05)  # the glove off by 0.2 rad after the re-donning at 1 s
    methods = {m: (truth_d + err, truth_j + 1.0) for m in METHODS}
    track = FusedTrack(
        t, truth_d + err, truth_j, np.ones((n, cv.N_DOF)), np.ones((n, 21)), np.ones((n, 3)), np.ones((n, 21)), methods
    )
    period = np.zeros(n, int)  # all visible
    summary = summarise([SessionResult("s", period, truth_j, truth_d, track, redon_s=(1.0,))])
    rows = summary["scenarios"]
    assert summary["frames"] == {"visible": 60, "visible_redon": 60, "all": 120}
    assert rows["visible"]["fused"]["angle_median_rad"] == pytest.approx(0.05)
    assert rows["visible_redon"]["fused"]["angle_median_rad"] == pytest.approx(0.2)
    assert "visible_redon" in format_summary(summary)
    # Without a re-donning the same ticks are one period.
    plain = summarise([SessionResult("s", period, truth_j, truth_d, track)])
    assert plain["frames"] == {"visible": 120, "all": 120}
