"""The tracker with a glove model on per-wear normalised readings: the wear followed while streaming."""

import numpy as np
import pytest

from handfusion.fusion.options import CalibrationOptions, TrackerOptions
from handfusion.fusion.tracker import Tracker
from handfusion.sensors.glove.data import GLOVE_HZ, simulate_wear
from handfusion.sensors.glove.normalisation import WearNormalisation


@pytest.fixture(scope="module")
def model(wear_normalised_ridge):
    return wear_normalised_ridge


@pytest.mark.slow
def test_a_re_donning_mid_session_is_noted_and_the_new_wear_normalised(model):
    first = simulate_wear(0, 40.0, np.random.default_rng(11))
    second = simulate_wear(0, 40.0, np.random.default_rng(12))  # taken off and put on again
    readings = np.concatenate([first.readings, second.readings + 40.0])  # and the sensors sit elsewhere
    angles = np.concatenate([first.angles, second.angles])
    tracker = Tracker(glove_model=model, options=TrackerOptions(calibration=CalibrationOptions(background=False)))
    assert tracker.glove_drift is None and tracker.wear_normaliser is not None
    seen = []
    for k, r in enumerate(readings):  # one sample at a time, as a live glove
        tracker.push_glove(k / GLOVE_HZ, r)
        seen.append(tracker._glove_reading(tracker._glove[-1])[0])
    # One new wear, whichever test found it first: the normaliser, the detector and the notes agree.
    assert tracker.wear_normaliser.wear == 1 and tracker.glove_wear.detector.wear == 1 and tracker.glove_wears == 2
    assert [line for line in tracker.issues if "re-donned" in line] == [
        line for line in tracker.issues if "glove re-donned (wear 2)" in line
    ]
    assert any("glove re-donned (wear 2)" in line for line in tracker.issues)
    # What the model reads late in the second wear is as good as the second wear normalised offline.
    late = slice(len(readings) - 600, None)
    offline = model.for_wear(WearNormalisation.from_readings(second.readings[-1800:] + 40.0))
    err_offline = np.sqrt(np.mean((offline.predict(readings[late]).angles - angles[late]) ** 2))
    err = np.sqrt(np.mean((tracker.glove_model.predict(np.array(seen)[late]).angles - angles[late]) ** 2))
    assert err < 1.2 * err_offline


def test_a_simulated_session_can_re_don_the_glove(tmp_path):
    from handfusion.camera import CameraIntrinsics
    from handfusion.io.recording import read_recording
    from handfusion.sim.scenarios import Scenario
    from handfusion.sim.session import SessionConfig, simulate_session

    def glove(redon):
        config = SessionConfig(
            duration_s=6.0,
            scenario=Scenario.from_name("visible", 6.0),
            seed=4,
            intrinsics=CameraIntrinsics.sr300_like(16, 12),
            glove_redon_s=redon,
        )
        rec = read_recording(simulate_session(config, tmp_path / f"s{len(redon)}.mcap"))
        return rec.streams["glove"].timestamps, rec.streams["glove"]["readings"], rec.metadata

    t, plain, meta = glove(())
    _, redonned, meta2 = glove((3.0,))
    assert "redon_s" not in meta["glove"] and meta2["glove"]["redon_s"] == [3.0]
    before, after = t < 3.0, t >= 3.0
    # The same motion: the first wear reads alike; the second sits elsewhere on the hand.
    assert np.median(np.abs(redonned[before] - plain[before])) < 0.5
    assert np.median(np.abs(redonned[after] - plain[after])) > 5 * np.median(np.abs(redonned[before] - plain[before]))
    with pytest.raises(ValueError, match="glove_redon_s"):
        SessionConfig(duration_s=6.0, glove_redon_s=(7.0,))


def test_until_the_wear_is_measured_the_raw_model_reads_the_glove_or_the_errors_count_more():
    import dataclasses

    from handfusion.sensors.glove.model import GloveModel

    wear = simulate_wear(1, 5.0, np.random.default_rng(13))  # under the normaliser's first 10 s
    options = TrackerOptions(calibration=CalibrationOptions(background=False))
    shipped = GloveModel.default(normalised=True)
    renamed = dataclasses.replace(shipped, sensor_names=tuple(f"sensor {i}" for i in range(shipped.n_sensors)))
    for glove_model in (shipped, renamed):
        tracker = Tracker(glove_model=glove_model, options=options)
        for k, r in enumerate(wear.readings):
            tracker.push_glove(k / GLOVE_HZ, r)
        t = (len(wear.readings) - 1) / GLOVE_HZ
        _, _, readings, glove, _ = tracker._observe(t)
        assert not tracker.wear_normaliser.measured
        if glove_model is shipped:  # the reference glove's sensors: the shipped raw model reads the raw sample
            np.testing.assert_array_equal(glove.angles, GloveModel.default().predict(wear.readings[-1][None]).angles)
        else:  # another glove: its own model, through the training wears' median, its errors counted more
            own = tracker.self_calibration.calibrator.predict(readings[None])
            np.testing.assert_array_equal(glove.angles, own.angles)
            np.testing.assert_allclose(glove.sigma, options.noise.unsettled_glove_factor * own.sigma)
