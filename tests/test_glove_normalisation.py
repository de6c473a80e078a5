import numpy as np
import pytest

from handfusion.sensors.glove.model import GloveModelError
from handfusion.sensors.glove.normalisation import NormalisationSettings, WearNormalisation, normalise_wears
from handfusion.sensors.glove.train import fit_ridge_model, fit_wear_normalised

S, D = 6, 3


def _motion(n, seed):
    """``(n, S)`` stretch of natural motion in [0, 1] and the ``(n, D)`` angles behind it."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 30.0
    angles = 0.5 + 0.45 * np.sin(t[:, None] * rng.uniform(0.5, 2.0, D) + rng.uniform(0, 6, D))
    mix = np.random.default_rng(99).uniform(0.2, 1.0, (D, S))  # the same glove for every wear
    stretch = angles @ mix / mix.sum(axis=0)
    return stretch, angles


def _wear(stretch, gain, offset, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    return offset + gain * stretch + noise * rng.standard_normal(stretch.shape)


def test_two_wears_of_the_same_motion_normalise_alike():
    stretch, _ = _motion(3000, 0)
    a = _wear(stretch, np.full(S, 40.0), np.full(S, 300.0))
    gain, offset = np.linspace(25.0, 60.0, S), np.linspace(250.0, 400.0, S)
    b = _wear(stretch, gain, offset)
    na, nb = WearNormalisation.from_readings(a), WearNormalisation.from_readings(b)
    np.testing.assert_allclose(nb.apply(b), na.apply(a), atol=1e-9)
    # Each sensor's range follows its gain, its midrange the offset.
    np.testing.assert_allclose(nb.range_pf / na.range_pf, gain / 40.0, rtol=1e-9)
    assert not na.faults and not na.kept_previous


def test_a_sensor_that_barely_moved_keeps_the_previous_range_and_the_wear_is_not_measured():
    from handfusion.sensors.glove.wear_normaliser import WearNormaliser

    stretch, _ = _motion(1800, 7)
    gain, offset = np.full(S, 40.0), np.full(S, 300.0)
    previous = WearNormalisation.from_readings(_wear(stretch, gain, offset))
    still = stretch.copy()
    still[:, :2] = 0.3 + 0.1 * (stretch[:, :2] - 0.5)  # two sensors' joints hardly move (a tenth of the range)
    x = _wear(still, gain, offset + 5.0)  # a new wear, its offsets 5 pF up
    norm = WearNormalisation.from_readings(x, expected_range_pf=previous.range_pf, previous=previous)
    # The moving sensors are measured (their new offset included); the still ones keep their range,
    # and their midrange moves only as far as their readings need to lie within it.
    np.testing.assert_allclose(norm.midrange_pf[2:], previous.midrange_pf[2:] + 5.0, atol=1e-9)
    np.testing.assert_array_equal(norm.range_pf[:2], previous.range_pf[:2])
    lo, hi = np.percentile(x[:, :2], [2, 98], axis=0)
    assert np.all(norm.midrange_pf[:2] - norm.range_pf[:2] / 2 <= lo + 1e-9)
    assert np.all(norm.midrange_pf[:2] + norm.range_pf[:2] / 2 >= hi - 1e-9)
    assert norm.measured_share == pytest.approx(4 / 6) and not norm.kept_previous
    # Their percentiles would have taken a tenth of the range for the whole: readings ten times too large.
    plain = WearNormalisation.from_readings(x)
    assert np.all(plain.range_pf[:2] < 0.15 * previous.range_pf[:2])
    # Streaming, such a wear is followed but not taken as measured.
    streamed = WearNormaliser(previous, _online(), previous.range_pf)
    streamed.push(x)
    assert streamed.measured_on_wear and not streamed.measured


def test_faulty_sensors_are_named_and_do_not_touch_the_others():
    stretch, _ = _motion(1000, 1)
    x = _wear(stretch, np.full(S, 40.0), np.full(S, 300.0), noise=0.3)
    clean = WearNormalisation.from_readings(x)
    bad = x.copy()
    bad[:, 1] = 321.5  # stuck
    bad[:, 2] = np.minimum(bad[:, 2], np.percentile(bad[:, 2], 60))  # clipped at full scale 40 % of the time
    bad[300:, 3] = 0.0  # disconnected
    bad[::2, 4] = np.nan  # half the samples lost
    norm = WearNormalisation.from_readings(bad)
    assert norm.faults == {1: "stuck", 2: "saturated", 3: "disconnected", 4: "missing"}
    assert list(norm.usable) == [True, False, False, False, False, True]
    for i in (0, 5):
        assert norm.midrange_pf[i] == clean.midrange_pf[i] and norm.range_pf[i] == clean.range_pf[i]
    assert np.all(np.isnan(norm.apply(bad)[:, 1:5]))
    assert "sensor 2 stuck" in norm.describe()


def test_a_noisy_stuck_sensor_is_found_against_the_expected_range():
    stretch, _ = _motion(1000, 2)
    x = _wear(stretch, np.full(S, 40.0), np.full(S, 300.0), noise=0.3)
    x[:, 0] = 310.0 + 0.1 * np.random.default_rng(5).standard_normal(len(x))  # noise, no motion
    expected = WearNormalisation.from_readings(_wear(stretch, np.full(S, 40.0), np.full(S, 300.0))).range_pf
    norm = WearNormalisation.from_readings(x, expected_range_pf=expected)
    assert norm.faults == {0: "stuck"} and not norm.kept_previous


def test_too_little_motion_keeps_the_previous_wear():
    stretch, _ = _motion(2000, 3)
    x = _wear(stretch, np.full(S, 40.0), np.full(S, 300.0), noise=0.3)
    previous = WearNormalisation.from_readings(x)
    still = x[:1] + 0.3 * np.random.default_rng(1).standard_normal((200, S))  # the hand at rest
    norm = WearNormalisation.from_readings(still, expected_range_pf=previous.range_pf, previous=previous)
    assert norm.kept_previous and "too little motion" in norm.note
    np.testing.assert_array_equal(norm.range_pf, previous.range_pf)
    few = WearNormalisation.from_readings(x[:5], NormalisationSettings(min_frames=30), previous=previous)
    assert few.kept_previous and "too few frames" in few.note


def test_a_normalised_model_serves_a_new_wear_that_a_raw_model_gets_wrong():
    rng = np.random.default_rng(7)
    xs, ys, wears = [], [], []
    for w in range(6):  # training wears: each sensor with its own gain and offset
        stretch, angles = _motion(1500, 10 + w)
        xs.append(_wear(stretch, rng.uniform(30, 50, S), rng.uniform(280, 320, S), noise=0.1, seed=w))
        ys.append(angles)
        wears.append(np.full(len(angles), w))
    x, y, wears = np.concatenate(xs), np.concatenate(ys), np.concatenate(wears)
    base = fit_wear_normalised(fit_ridge_model, x, y, wears)
    raw = fit_ridge_model(x, y)
    assert base.wear_normalised and not raw.wear_normalised
    stretch, angles = _motion(1500, 50)
    new = _wear(stretch, rng.uniform(18, 25, S), rng.uniform(330, 360, S), noise=0.1, seed=50)  # outside training
    model = base.for_wear(WearNormalisation.from_readings(new, expected_range_pf=base.population_normalisation().range_pf))
    err = np.sqrt(np.mean((model.predict(new).angles - angles) ** 2))
    err_raw = np.sqrt(np.mean((raw.predict(new).angles - angles) ** 2))
    assert err < 0.1 * err_raw  # the label-free limit: the new wear's motion fills its range unlike the others'
    assert err < 0.1
    with pytest.raises(GloveModelError, match="raw readings"):
        raw.for_wear(WearNormalisation.identity(S))


def test_a_sensor_left_out_by_the_normalisation_is_flagged_by_the_model():
    stretch, angles = _motion(3000, 4)
    x = _wear(stretch, np.full(S, 40.0), np.full(S, 300.0), noise=0.1)
    wears = np.repeat(np.arange(3), 1000)
    base = fit_wear_normalised(fit_ridge_model, x, angles, wears)
    bad = x.copy()
    bad[:, 2] = 305.0
    norm = WearNormalisation.from_readings(bad)
    est = base.for_wear(norm).predict(bad)
    assert est.bad_sensors == ("s2",)
    assert np.all(np.isfinite(est.angles))
    assert np.sqrt(np.mean((est.angles - angles) ** 2)) < 0.1


def test_normalise_wears_normalises_each_wear_by_itself():
    stretch, _ = _motion(1000, 5)
    x = np.concatenate([_wear(stretch, np.full(S, 40.0), np.full(S, 300.0)), _wear(stretch, np.full(S, 20.0), np.full(S, 350.0))])
    u, norms = normalise_wears(x, np.repeat([0, 1], 1000))
    np.testing.assert_allclose(u[:1000], u[1000:], atol=1e-9)
    assert len(norms) == 2


# --------------------------------------------------------------------------- streaming


def _stream(seconds, seed, rate=30.0):
    stretch, _ = _motion(int(seconds * rate), seed)
    return stretch


def _online(rate=30.0):
    from handfusion.sensors.glove.wear_normaliser import OnlineNormalisationSettings

    return OnlineNormalisationSettings(rate_hz=rate, window_s=30.0, min_window_s=10.0, step_s=1.0)


def test_streaming_measures_the_wear_and_notes_nothing_more():
    from handfusion.sensors.glove.wear_normaliser import WearNormaliser

    x = _wear(_stream(90, 20), np.linspace(20, 50, S), np.linspace(250, 400, S), noise=0.2)
    norm = WearNormaliser(WearNormalisation.identity(S), _online())
    norm.push(x)
    truth = WearNormalisation.from_readings(x[-900:])
    np.testing.assert_allclose(norm.normalisation.range_pf, truth.range_pf, rtol=0.1)
    assert norm.wear == 0 and norm.notes == [] and norm.version > 0


def test_a_re_donning_is_detected_and_the_new_wear_normalised():
    from handfusion.sensors.glove.wear_normaliser import WearNormaliser

    stretch = _stream(120, 21)
    gain1, off1 = np.full(S, 40.0), np.full(S, 300.0)
    gain2, off2 = np.full(S, 28.0), np.full(S, 380.0)  # put on again: every sensor sits elsewhere
    x = np.concatenate([_wear(stretch[:1800], gain1, off1, 0.2), _wear(stretch[1800:], gain2, off2, 0.2, seed=1)])
    norm = WearNormaliser(WearNormalisation.identity(S), _online())
    norm.push(x[:1801])  # the last update of the first wear is at frame 1800
    before = norm.normalisation
    norm.push(x[1801 : 1800 + 90])  # 3 s after
    assert norm.wear == 1 and norm.notes == [] and norm.jump == f"{S} of {S} sensors' readings jumped"
    np.testing.assert_allclose(norm.normalisation.range_pf, before.range_pf)  # ranges wait for the motion
    norm.push(x[1890:])
    expected = WearNormalisation.from_readings(x[-900:])
    np.testing.assert_allclose(norm.normalisation.midrange_pf, expected.midrange_pf, atol=0.05 * expected.range_pf.min())
    np.testing.assert_allclose(norm.normalisation.range_pf, expected.range_pf, rtol=0.02)  # re-measured: 28/40 of before


def test_slow_drift_is_followed_not_taken_for_a_re_donning():
    from handfusion.sensors.glove.wear_normaliser import WearNormaliser

    stretch = _stream(180, 22)
    drift = np.linspace(0.0, 15.0, len(stretch))[:, None]  # pF over 3 min, the range is about 24 pF
    x = _wear(stretch, np.full(S, 40.0), np.full(S, 300.0), 0.2) + drift
    norm = WearNormaliser(WearNormalisation.identity(S), _online())
    norm.push(x)
    frozen = WearNormalisation.from_readings(x[:900])
    assert norm.wear == 0
    err = np.abs(norm.normalisation.midrange_pf - WearNormalisation.from_readings(x[-900:]).midrange_pf)
    assert np.all(err < 0.2 * np.abs(frozen.midrange_pf - WearNormalisation.from_readings(x[-900:]).midrange_pf))


def test_streaming_is_chunk_invariant_and_a_stuck_sensor_is_no_re_donning():
    from handfusion.sensors.glove.wear_normaliser import WearNormaliser

    x = _wear(_stream(60, 23), np.full(S, 40.0), np.full(S, 300.0), 0.2)
    x[900:, 3] = 0.0  # disconnected half-way
    a, b = WearNormaliser(WearNormalisation.identity(S), _online()), WearNormaliser(WearNormalisation.identity(S), _online())
    a.push(x)
    for chunk in np.array_split(x, 97):
        b.push(chunk)
    np.testing.assert_array_equal(a.normalisation.range_pf, b.normalisation.range_pf)
    assert a.notes == b.notes and a.version == b.version
    assert a.wear == 0 and a.normalisation.faults == {3: "disconnected"}


def test_a_held_grip_is_not_taken_for_drift():
    from handfusion.sensors.glove.wear_normaliser import WearNormaliser

    x = _wear(_stream(90, 24), np.full(S, 40.0), np.full(S, 300.0), 0.2)
    grip = np.median(x[:1500], axis=0)  # an object held mid-range for the last 40 s
    x[1500:] = grip + 0.2 * np.random.default_rng(2).standard_normal((len(x) - 1500, S))
    norm = WearNormaliser(WearNormalisation.identity(S), _online())
    norm.push(x[:1500])
    before = norm.normalisation
    norm.push(x[1500:])
    # While the window still holds most of the motion it is re-measured, then the last one stays:
    # the 30 s window of the grip alone would shrink every range to the noise.
    assert np.all(norm.normalisation.range_pf > 0.8 * before.range_pf)
    assert np.all(WearNormalisation.from_readings(x[-900:]).range_pf < 0.1 * before.range_pf)
    assert norm.wear == 0


def test_a_sensor_that_never_reads_is_named_without_a_warning(recwarn):
    stretch, _ = _motion(500, 6)
    x = _wear(stretch, np.full(S, 40.0), np.full(S, 300.0), 0.2)
    x[:, 5] = np.nan
    assert WearNormalisation.from_readings(x).faults == {5: "missing"}
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


@pytest.mark.slow
def test_the_default_models_train_on_normalised_readings():
    from dataclasses import replace

    from handfusion.sensors.glove.data import simulate_dataset
    from handfusion.sensors.glove.train import LayoutConfig, fit_default_models
    from handfusion.sim.glove import GloveSimulator

    x, y, wears = simulate_dataset(range(100, 104), 1, 0.5, np.random.default_rng(0))
    run = fit_default_models(
        x,
        y,
        wears,
        {},
        GloveSimulator().layout,
        progress=False,
        config=replace(LayoutConfig(), epochs=1, hidden=16),
        normalised=True,
    )
    for model in (run.layout, run.ridge):
        assert model.wear_normalised and model.info["wear_normalised"]
        assert model.sensor_response().n_sensors == x.shape[1]  # what from_labels needs
        est = model.for_wear(model.population_normalisation()).predict(x[:50])
        assert np.all(np.isfinite(est.angles))


# --------------------------------------------------------------------------- from labels


def _trained(seed=0, wears=6):
    """A per-wear normalised ridge model on ``wears`` wears of one glove (a common gain per wear
    times a small per-sensor one, and an offset per sensor)."""
    rng = np.random.default_rng(seed)
    xs, ys, ids = [], [], []
    for w in range(wears):
        stretch, angles = _motion(1500, 10 + w)
        gain = rng.uniform(30, 50) * rng.uniform(0.95, 1.05, S)
        xs.append(_wear(stretch, gain, rng.uniform(280, 320, S), noise=0.1, seed=w))
        ys.append(angles)
        ids.append(np.full(len(angles), w))
    return fit_wear_normalised(fit_ridge_model, np.concatenate(xs), np.concatenate(ys), np.concatenate(ids))


def test_the_sensor_response_travels_with_the_model(tmp_path):
    from handfusion.sensors.glove.model import load_glove_model

    base = _trained()
    response = base.sensor_response()
    assert response is not None and response.n_sensors == S and response.n_outputs == D
    # The synthetic stretch is linear in the angles: the response predicts a new wear's normalised
    # reading to within a few percent of its range (the percentiles of one motion and another differ).
    stretch, angles = _motion(1500, 70)
    x = _wear(stretch, np.full(S, 40.0), np.full(S, 300.0))
    u = WearNormalisation.from_readings(x).apply(x)
    assert np.sqrt(np.mean((response.predict(angles) - u) ** 2)) < 0.05
    assert np.all(response.residual_sd < 0.05)
    again = load_glove_model(base.save(tmp_path / "m.npz")).sensor_response()
    np.testing.assert_array_equal(again.weight, response.weight)
    assert again.gain_sd == response.gain_sd
    np.testing.assert_array_equal(again.sensor_gain_sd, response.sensor_gain_sd)


def test_labels_over_part_of_the_motion_give_the_wear_where_percentiles_cannot():
    base = _trained()
    response, population = base.sensor_response(), base.population_normalisation()
    stretch, angles = _motion(3000, 60)
    gain, offset = 22.0 * np.linspace(0.97, 1.03, S), np.linspace(330.0, 360.0, S)  # a small hand, outside training
    x = _wear(stretch, gain, offset, noise=0.1, seed=60)
    truth = WearNormalisation.from_readings(x)  # the whole motion: the wear's own normalisation
    part = slice(0, 150)  # 5 s at 30 Hz: part of the range of motion
    assert np.median(np.ptp(stretch[part], axis=0) / np.ptp(stretch, axis=0)) < 0.7
    labelled = WearNormalisation.from_labels(x[part], angles[part], response, population)
    readings_only = WearNormalisation.from_readings(x[part])
    assert not labelled.kept_previous and not labelled.faults
    err = np.abs(labelled.range_pf / truth.range_pf - 1)
    assert err.max() < 0.15  # (the percentiles of one motion and another differ by about a tenth)
    assert np.abs(readings_only.range_pf / truth.range_pf - 1).max() > 3 * err.max()
    assert np.abs(labelled.midrange_pf - truth.midrange_pf).max() < 0.1 * truth.range_pf.min()
    # And the model for that wear: within the noise of the wear's own normalisation, far better than the readings'.
    rest = slice(150, None)
    errs = {
        k: np.sqrt(np.mean((base.for_wear(n).predict(x[rest]).angles - angles[rest]) ** 2))
        for k, n in (("labels", labelled), ("readings", readings_only), ("truth", truth))
    }
    assert errs["labels"] < 1.5 * errs["truth"] + 0.005
    assert errs["labels"] < 0.5 * errs["readings"]


def test_a_still_labelled_window_keeps_the_previous_wear():
    base = _trained()
    response, population = base.sensor_response(), base.population_normalisation()
    stretch, angles = _motion(300, 61)
    x = _wear(stretch, np.full(S, 40.0), np.full(S, 300.0), noise=0.1, seed=61)
    still = np.repeat(x[:1], 60, axis=0) + 0.1 * np.random.default_rng(2).standard_normal((60, S))
    norm = WearNormalisation.from_labels(still, np.repeat(angles[:1], 60, axis=0), response, population)
    assert norm.kept_previous and "too little motion" in norm.note
    np.testing.assert_array_equal(norm.range_pf, population.range_pf)
    few = WearNormalisation.from_labels(x[:10], angles[:10], response, population)
    assert few.kept_previous and "too few labelled frames" in few.note
    with pytest.raises(ValueError, match="same frames"):
        WearNormalisation.from_labels(x[:10], angles[:9], response, population)


def test_a_faulty_sensor_in_a_labelled_window_is_named_and_does_not_poison_the_others():
    base = _trained()
    response, population = base.sensor_response(), base.population_normalisation()
    stretch, angles = _motion(300, 62)
    x = _wear(stretch, 30.0 * np.ones(S), np.full(S, 310.0), noise=0.1, seed=62)
    clean = WearNormalisation.from_labels(x, angles, response, population)
    bad = x.copy()
    bad[:, 1] = 321.5  # stuck
    bad[100:, 3] = 0.0  # disconnected two thirds of the way
    bad[:, 4] = bad[:, 4] * 40.0  # a short circuit: wildly off, and moving
    norm = WearNormalisation.from_labels(bad, angles, response, population)
    assert norm.faults == {1: "stuck", 3: "disconnected"}
    assert not norm.usable[1] and not norm.usable[3]
    # The other sensors' ranges and offsets are measured as without the faults (sensor 4 aside: its
    # own range is what it is, but it must not move the wear's common gain for the others).
    for i in (0, 2, 5):
        assert abs(norm.range_pf[i] / clean.range_pf[i] - 1) < 0.05
        assert abs(norm.midrange_pf[i] - clean.midrange_pf[i]) < 0.05 * clean.range_pf[i]


def test_coverage_settings_out_of_range_are_refused_by_name():
    from handfusion.sensors.glove.wear_normaliser import OnlineNormalisationSettings

    with pytest.raises(ValueError, match="min_sensor_coverage"):
        NormalisationSettings(min_sensor_coverage=-0.1)
    with pytest.raises(ValueError, match="min_measured_share"):
        OnlineNormalisationSettings(min_measured_share=1.5)
