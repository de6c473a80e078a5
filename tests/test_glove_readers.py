"""What reads the glove in the tracker: the per-output choice between a per-wear normalised model and
its calibrated raw companion, scored on the camera's new labels."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handfusion.fusion.glove_readers import GloveReaderChoice, GloveReaders
from handfusion.fusion.glove_wear import GloveWearStage
from handfusion.fusion.options import TrackerOptions
from handfusion.sensors.glove.model import GloveEstimate, GloveModel

D = 20


def _estimate(value: float, n: int = 1) -> GloveEstimate:
    return GloveEstimate(np.full((n, D), value), np.full((n, D), 0.5), np.full((n, D), 0.1), np.ones((n, 44), bool))


def _labels(rng, n):
    return rng.uniform(-0.5, 1.0, (n, D))


def test_each_output_is_read_by_the_reader_with_the_smaller_error_on_new_labels():
    rng = np.random.default_rng(0)
    choice = GloveReaderChoice(np.ones(D), window=300, min_labels=60)
    y = _labels(rng, 100)
    noise_small, noise_large = rng.normal(0, 0.01, y.shape), rng.normal(0, 0.1, y.shape)
    first = np.arange(D) < 8  # the normalised model reads the first 8 outputs better, the raw companion the rest
    normalised = y + np.where(first, noise_small, noise_large)
    raw = y + np.where(first, noise_large, noise_small)
    choice.score(normalised[:50], raw[:50], y[:50], np.ones((50, D)))
    assert choice.normalised_outputs.all()  # 50 labels: too few to judge, the normalised model reads on
    choice.score(normalised[50:], raw[50:], y[50:], np.ones((50, D)))
    np.testing.assert_array_equal(choice.normalised_outputs, first)
    merged = choice.merged(_estimate(1.0), lambda: _estimate(2.0))
    np.testing.assert_array_equal(merged.angles[0], np.where(first, 1.0, 2.0))
    choice.new_wear()  # a new wear: the old wear's scores say nothing of it
    assert choice.normalised_outputs.all()


def test_unsure_labels_and_missing_ones_are_not_scored():
    rng = np.random.default_rng(1)
    choice = GloveReaderChoice(np.ones(D), min_labels=10, min_confidence=0.5)
    y = _labels(rng, 40)
    conf = np.full(y.shape, 0.9)
    conf[:, 3] = 0.2  # output 3: only unsure labels, on which the normalised model is far off
    y_missing = y.copy()
    y_missing[:, 4] = np.nan  # output 4: no labels at all
    normalised, raw = y + 0.01, y + 0.05
    normalised[:, 3] += 1.0
    choice.score(normalised, raw, y_missing, conf)
    assert choice.normalised_outputs.all()


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 40))
def test_only_the_last_window_of_labels_decides(seed, window):
    rng = np.random.default_rng(seed)
    choice = GloveReaderChoice(np.ones(D), window=window, min_labels=1)
    y = _labels(rng, 2 * window)
    # The normalised model was worse on the older labels and better on the last window's.
    normalised = np.concatenate([y[:window] + 0.3, y[window:] + 0.01])
    raw = y + 0.1
    choice.score(normalised, raw, y, np.ones(y.shape))
    assert choice.normalised_outputs.all()


def test_the_shipped_normalised_model_calibrates_its_raw_companion_and_another_glove_its_own():
    import dataclasses

    options = TrackerOptions()
    shipped = GloveModel.default(normalised=True)
    reference = shipped.for_wear(shipped.population_normalisation())
    wear = GloveWearStage.for_tracker(shipped, options.calibration, 60.0)
    readers = GloveReaders(reference, shipped, wear, options, 60.0)
    assert readers.calibrates_fallback and readers.calibrated_model is readers.fallback
    assert not readers.fallback.wear_normalised and readers.drift is not None
    assert readers.calibration.glove == options.calibration.glove
    # Another glove's normalised model has no raw companion: the label fit alone calibrates it.
    renamed = dataclasses.replace(shipped, sensor_names=tuple(f"sensor {i}" for i in range(shipped.n_sensors)))
    wear = GloveWearStage.for_tracker(renamed, options.calibration, 60.0)
    readers = GloveReaders(renamed.for_wear(renamed.population_normalisation()), renamed, wear, options, 60.0)
    assert readers.fallback is None and readers.choice is None and readers.calibration.glove == "off"
    # A model on raw readings: read and calibrated as it is.
    raw = GloveModel.default()
    readers = GloveReaders(raw, raw, GloveWearStage.for_tracker(raw, options.calibration, 60.0), options, 60.0)
    assert readers.calibrated_model is raw and readers.choice is None and readers.calibration is options.calibration


@pytest.mark.parametrize("settled", [False, True])
def test_a_wear_not_settled_is_read_by_the_calibrated_raw_companion(settled):
    from handfusion.sensors.glove.calibrator import GloveCalibrator

    options = TrackerOptions()
    shipped = GloveModel.default(normalised=True)
    reference = shipped.for_wear(shipped.population_normalisation())
    readers = GloveReaders(reference, shipped, GloveWearStage.for_tracker(shipped, options.calibration, 60.0), options, 60.0)
    calibrator = GloveCalibrator(readers.fallback)
    rng = np.random.default_rng(3)
    raw = rng.uniform(20.0, 80.0, (200, shipped.n_sensors))
    calibrator.update(raw, rng.uniform(0.0, 0.6, (200, D)), refit=True)  # a calibration away from the shipped mapping
    normalised = shipped.population_normalisation().midrange_pf + 0.1 * (raw[0] - raw[0].mean())
    glove = readers.estimate(calibrator, normalised, settled, raw[0], raw[0])
    calibrated = calibrator.predict(raw[:1]).angles
    if settled:  # until labels say otherwise, the normalised model reads a settled wear
        np.testing.assert_array_equal(glove.angles, reference.predict(normalised[None]).angles)
    else:
        np.testing.assert_array_equal(glove.angles, calibrated)
        assert not np.allclose(calibrated, readers.fallback.predict(raw[:1]).angles)
