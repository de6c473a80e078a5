"""Drift tracking of the glove sensors from the low envelope of their readings (no labels)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handfusion.errors import GloveModelError
from handfusion.sensors.glove import GloveCalibrator, GloveModel
from handfusion.sensors.glove.data import depth_labels, simulate_wear
from handfusion.sensors.glove.drift import DriftSettings, DriftTracker
from handfusion.sensors.glove.normalisation import WearNormalisation

FAST = DriftSettings(window_s=10.0, step_s=0.5)  # a short window keeps the synthetic sessions short


@pytest.fixture(scope="module")
def model() -> GloveModel:
    return GloveModel.default()


def test_a_per_wear_normalised_model_is_refused_by_name():
    with pytest.raises(GloveModelError, match="per-wear normalised"):
        DriftTracker(GloveModel.default(normalised=True))


@pytest.fixture(scope="module")
def session():
    """An unseen user opening and closing the hand, one window's worth of readings played 4 times
    over (so every full window holds the same readings and the floor stays put): ``(t, readings)``."""
    rec = simulate_wear(3, FAST.window_s, np.random.default_rng(11))
    x = np.tile(rec.readings.astype(float), (4, 1))
    return np.arange(len(x)) / FAST.rate_hz, x


def bound(model, s: DriftSettings = FAST) -> np.ndarray:
    return s.max_offset_sd * model.offset_sd * model.input_scale


def test_readings_pass_unchanged_until_the_first_window_is_full(model, session):
    t, x = session
    out = DriftTracker(model, FAST).push(x)
    early = t < FAST.window_s
    np.testing.assert_array_equal(out[early], x[early])


def test_an_offset_that_appears_later_is_removed(model, session):
    """An offset added to every sensor after the reference is found and taken off again."""
    t, x = session
    step = 0.5 * bound(model)
    shifted = np.where((t >= 15.0)[:, None], x + step, x)
    plain, moved = DriftTracker(model, FAST), DriftTracker(model, FAST)
    out_plain, out_moved = plain.push(x), moved.push(shifted)
    # Once the window holds only shifted frames, the correction is the offset.
    np.testing.assert_allclose(plain.drift_pf, 0.0, atol=1e-9)
    np.testing.assert_allclose(moved.drift_pf, step, atol=1e-6)
    late = t >= 15.0 + FAST.window_s + FAST.step_s
    np.testing.assert_allclose(out_moved[late], out_plain[late], atol=1e-6)
    np.testing.assert_array_equal(out_plain, x)


def test_a_floor_move_beyond_drift_is_not_believed(model, session):
    """A jump far beyond the sensors' offset spread (a grip held for the window) is not removed."""
    t, x = session
    jump = 10.0 * bound(model)
    tracker = DriftTracker(model, FAST)
    tracker.push(np.where((t >= 15.0)[:, None], x + jump, x))
    assert np.all(np.abs(tracker.drift_pf) <= bound(model) + 1e-9)


@pytest.fixture(scope="module")
def wear(session):
    """The shipped per-wear normalised model read for the session's wear, and that wear's normalisation."""
    normalised = GloveModel.default(normalised=True)
    population = normalised.population_normalisation()
    _, x = session
    norm = WearNormalisation.from_readings(x, expected_range_pf=population.range_pf, previous=population)
    return normalised.for_wear(norm), norm


def test_with_the_wears_normalisation_the_bound_is_a_share_of_each_sensors_range(wear, session):
    """A per-wear normalised model's offset spread is that of wears lined up by their normalisation:
    given the wear, an offset of a tenth of each sensor's range (beyond that spread) is followed,
    and a jump of half the range (a held grip) is not believed beyond ``max_range_share`` of it."""
    model, norm = wear
    t, x = session
    step = 0.1 * norm.range_pf
    assert np.all(step > bound(model))  # what the model's offset spread alone would not believe
    moved = DriftTracker(model, FAST, norm)
    moved.push(np.where((t >= 15.0)[:, None], x + step, x))
    np.testing.assert_allclose(moved.drift_pf, step, atol=1e-6)
    jumped = DriftTracker(model, FAST, norm)
    jumped.push(np.where((t >= 15.0)[:, None], x + 0.5 * norm.range_pf, x))
    assert np.all(np.abs(jumped.drift_pf) <= FAST.max_range_share * norm.range_pf + 1e-9)
    with pytest.raises(ValueError, match="normalisation is for 3 sensors"):
        DriftTracker(model, FAST, WearNormalisation(np.zeros(3), np.ones(3)))


def test_a_missing_sensor_passes_through_and_leaves_the_others_alone(model, session):
    _, x = session
    broken = x.copy()
    broken[:, 5] = np.nan
    a, b = DriftTracker(model, FAST).push(x), DriftTracker(model, FAST).push(broken)
    assert np.isnan(b[:, 5]).all()
    np.testing.assert_array_equal(np.delete(a, 5, axis=1), np.delete(b, 5, axis=1))


@settings(max_examples=15, deadline=None)
@given(st.lists(st.integers(1, 900), min_size=1, max_size=8))
def test_any_split_into_pushes_gives_the_same_readings(model, session, sizes):
    _, x = session
    whole = DriftTracker(model, FAST).push(x)
    tracker, parts, start = DriftTracker(model, FAST), [], 0
    for n in sizes * (len(x) // sum(sizes) + 1):
        if start >= len(x):
            break
        parts.append(tracker.push(x[start : start + n]))
        start += n
    np.testing.assert_array_equal(np.concatenate(parts), whole)
    one = DriftTracker(model, FAST)
    np.testing.assert_array_equal(one.push(x[0]), whole[0])


def test_frame_by_frame_gives_the_same_readings(model, session):
    t, x = session
    shifted = np.where((t >= 15.0)[:, None], x + 0.5 * bound(model), x)  # so that the correction moves
    whole = DriftTracker(model, FAST).push(shifted)
    one = DriftTracker(model, FAST)
    np.testing.assert_array_equal(np.array([one.push(row) for row in shifted]), whole)
    assert np.all(one.drift_pf != 0)


def test_settings_are_checked():
    with pytest.raises(ValueError, match="step_s"):
        DriftSettings(window_s=1.0, step_s=2.0)
    with pytest.raises(ValueError, match="quantile"):
        DriftSettings(quantile=1.5)
    with pytest.raises(ValueError, match="max_range_share"):
        DriftSettings(max_range_share=-0.1)


def _calibrated_errors(reader):
    """Mean glove error (rad) 1-3 minutes after a calibration on the first minute's depth labels, with
    and without drift tracking, over three unseen users; ``reader(rec)`` gives the model for the
    wear and its drift tracker."""
    with_drift, without = [], []
    for user in (30, 31, 32):
        rng = np.random.default_rng([5, user])
        rec = simulate_wear(user, 180.0, rng)
        labels = depth_labels(rec, rng, 0.0, 60.0)
        test = rec.window(120.0, 180.0)
        model, tracker = reader(rec)
        corrected = tracker.push(rec.readings)
        for readings, out in ((corrected, with_drift), (rec.readings, without)):
            cal = GloveCalibrator(model)
            cal.update(readings[labels.frames], labels.angles, labels.confidence, refit=True)
            out.append(np.abs(cal.predict(readings[test]).angles - rec.angles[test]).mean())
    return np.mean(with_drift), np.mean(without)


@pytest.mark.slow
def test_drift_tracking_keeps_a_calibration_right_minutes_later(model):
    """Calibrated on the first minute, tested 1-3 minutes later: the sensors' drift since the
    calibration is followed, and the glove's error falls (three unseen users)."""
    with_drift, without = _calibrated_errors(lambda rec: (model, DriftTracker(model)))
    assert with_drift < 0.95 * without


@pytest.mark.slow
def test_drift_tracking_keeps_a_normalised_models_calibration_right_minutes_later():
    """The same with the per-wear normalised model, normalised on the calibration minute's readings
    and its drift bounded by the wear's ranges: the error falls by far more than a twentieth."""
    normalised = GloveModel.default(normalised=True)
    population = normalised.population_normalisation()

    def reader(rec):
        norm = WearNormalisation.from_readings(
            rec.readings[rec.t < 60.0], expected_range_pf=population.range_pf, previous=population
        )
        return normalised.for_wear(norm), DriftTracker(normalised.for_wear(norm), normalisation=norm)

    with_drift, without = _calibrated_errors(reader)
    assert with_drift < 0.8 * without
