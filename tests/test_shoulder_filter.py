"""The shoulder filter: the shoulder's acceleration from the upper-arm IMU, tracked between and without
camera measurements (handfusion.sensors.imu.shoulder), and the tracker's use of it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from handfusion.fusion.imu_chain import ImuChain
from handfusion.fusion.options import CalibrationOptions, ImuOptions, NoiseOptions
from handfusion.fusion.self_calibration import next_arm_refit_s
from handfusion.hand.rotations import matrix_from_rotvec
from handfusion.io.recording import read_recording
from handfusion.sensors.imu import frames
from handfusion.sensors.imu.calibration import ArmCalibration, ArmPrior, nominal_mountings
from handfusion.sensors.imu.shoulder import ShoulderFilter, ShoulderFilterSettings, shoulder_acceleration, track_shoulder
from handfusion.sim.imu import ImuErrors, ImuNoise, simulate_imu
from handfusion.sim.session import SessionConfig, simulate_session
from handfusion.wearable import GRAVITY_CAMERA, SEGMENTS

RATE_HZ = 100.0
LEVER_MM = np.array([0.0, 140.0, -40.0])  # the IMU from the shoulder, sensor frame


def _arm_motion(t):
    """An upper arm swinging about two axes: ``(n, 3, 3)`` sensor-to-camera rotations."""
    rotvec = np.column_stack([0.6 * np.sin(2 * np.pi * 0.5 * t), 0.3 * np.sin(2 * np.pi * 0.23 * t + 1.0), 0.2 + 0 * t])
    return matrix_from_rotvec(rotvec)


def _sway(t, amplitude_mm):
    """The shoulder swaying at 0.35 Hz (and 0.8 Hz), ``(n, 3)`` mm."""
    a = np.asarray(amplitude_mm, float)
    return (
        np.array([-180.0, 200.0, 790.0])
        + a * np.sin(2 * np.pi * 0.35 * t)[:, None]
        + 0.2 * a * np.sin(2 * np.pi * 0.8 * t + 0.5)[:, None]
    )


def _imu(t, shoulder, rot, noise, seed=0):
    """The upper-arm IMU's readings and the shoulder's acceleration the filter is driven by (true orientations)."""
    rng = np.random.default_rng(seed)
    position = shoulder + np.einsum("nij,j->ni", rot, LEVER_MM)
    samples = simulate_imu(t, rot, position, rng, noise=noise, world_gravity=GRAVITY_CAMERA)
    to_earth = frames.NWU_TO_CAMERA.T @ rot  # sensor-to-NWU, as an AHRS gives it
    return shoulder_acceleration(t, to_earth, frames.NWU_TO_CAMERA, samples.gyro, samples.accel, LEVER_MM)


def _second_difference_mm(t, x):
    dt = t[1] - t[0]
    a = np.zeros_like(x)
    a[1:-1] = (x[2:] - 2 * x[1:-1] + x[:-2]) / dt**2
    a[0], a[-1] = a[1], a[-2]
    return a


def test_the_acceleration_is_the_shoulders_without_the_lever_arm():
    # A perfect IMU: the specific force less gravity and the lever-arm terms is the shoulder's own
    # acceleration, the second difference of its path (the IMU itself accelerates far more).
    t = np.arange(0.0, 8.0, 1 / RATE_HZ)
    shoulder, rot = _sway(t, [40.0, 100.0, 20.0]), _arm_motion(t)
    acc = _imu(t, shoulder, rot, ImuNoise.none())
    truth = _second_difference_mm(t, shoulder)
    imu_position = shoulder + np.einsum("nij,j->ni", rot, LEVER_MM)
    inner = slice(5, -5)
    err = np.linalg.norm(acc - truth, axis=1)[inner]
    lever = np.linalg.norm(_second_difference_mm(t, imu_position) - truth, axis=1)[inner]
    # The lever arm's part is large here and is taken out to within a few per cent (the gyro's rate of
    # change by backward differences is half a sample late).
    assert lever.max() > 500.0
    assert err.max() < 0.05 * lever.max()
    assert np.sqrt(np.mean(err**2)) < 0.04 * np.sqrt(np.mean(lever**2))


def _measurements(t, shoulder, sd_mm, every, seed=1):
    rng = np.random.default_rng(seed)
    k = np.arange(0, len(t), every)
    return t[k], shoulder[k] + rng.normal(0.0, sd_mm, (len(k), 3))


def test_a_swaying_shoulder_is_tracked_between_and_after_the_depth_frames():
    t = np.arange(0.0, 30.0, 1 / RATE_HZ)
    shoulder, rot = _sway(t, [40.0, 100.0, 20.0]), _arm_motion(t)
    acc = _imu(t, shoulder, rot, ImuNoise())  # the default (uncalibrated) biases: 20 mg per axis
    sd = 8.0
    mt, z = _measurements(t, shoulder, sd, every=3)  # a depth frame every 30 ms
    settings = ShoulderFilterSettings()
    gap_s = 0.9 * settings.leak_after_s  # a short gap, bridged by the acceleration alone
    gap = (mt > 20.0) & (mt < 20.0 + gap_s)
    far = np.broadcast_to(shoulder.mean(axis=0) + [0.0, 300.0, 0.0], shoulder.shape)  # no help: the spring is off
    est = track_shoulder(t, acc, mt[~gap], z[~gap], target=far, settings=settings)
    err = np.linalg.norm(est - shoulder, axis=1)
    measured = (t > 5.0) & (t < 20.0)
    # Better than the measurements themselves (8 mm per axis: 13.9 mm rms in 3D) while they come, and
    # than the last one held over the gap (the shoulder moves by up to 60 mm in it).
    raw = np.linalg.norm(z - shoulder[np.searchsorted(t, mt)], axis=1)
    assert np.sqrt(np.mean(err[measured] ** 2)) < 0.6 * np.sqrt(np.mean(raw**2))
    in_gap = (t > 20.0) & (t < 20.0 + gap_s)
    last = np.flatnonzero(mt <= 20.0)[-1]
    held = np.linalg.norm(shoulder[in_gap] - z[last], axis=1)
    assert held.max() > 30.0
    assert err[in_gap].max() < 0.5 * held.max()
    assert err[in_gap].mean() < 0.15 * held.mean() + 3.0  # (the measurements' velocity alone: 0.36 of it)


def test_a_still_shoulder_stays_still_under_the_accelerometers_bias():
    # The arm moves, the shoulder does not; the accelerometer's biases (20 mg per axis) turn with the arm.
    t = np.arange(0.0, 40.0, 1 / RATE_HZ)
    shoulder, rot = _sway(t, [0.0, 0.0, 0.0]), _arm_motion(t)
    noise = ImuNoise()
    errors = ImuErrors.sample(np.random.default_rng(3), noise)
    rng = np.random.default_rng(0)
    position = shoulder + np.einsum("nij,j->ni", rot, LEVER_MM)
    samples = simulate_imu(t, rot, position, rng, noise=noise, errors=errors)
    to_earth = frames.NWU_TO_CAMERA.T @ rot
    acc = shoulder_acceleration(t, to_earth, frames.NWU_TO_CAMERA, samples.gyro, samples.accel, LEVER_MM)
    settings = ShoulderFilterSettings()
    gap_s = 0.9 * settings.leak_after_s
    mt, z = _measurements(t, shoulder, 8.0, every=3)
    short = (mt % 2.0 > 1.0) & (mt % 2.0 < 1.0 + gap_s)  # a short gap every 2 s (frames the camera lost)
    seen = (mt < 20.0) & ~short  # then 20 s without the camera
    target = shoulder + [5.0, -5.0, 5.0]  # where the anchors put it
    est = track_shoulder(t, acc, mt[seen], z[seen], target=target, settings=settings)
    err = np.linalg.norm(est - shoulder, axis=1)
    # In a short gap the bias, learnt while measured, may have turned with the arm by up to twice its size:
    # at most half of that times the gap squared more than the error while measured.
    bias = 1000.0 * np.linalg.norm(errors.accel_bias)
    in_gaps = (t % 2.0 > 1.0) & (t % 2.0 < 1.0 + gap_s) & (t > 5.0) & (t < 20.0)
    measured = (t > 5.0) & (t < 20.0) & ~in_gaps
    assert err[in_gaps].max() < 3.0 * np.sqrt(np.mean(err[measured] ** 2)) + 0.5 * 2.0 * bias * gap_s**2
    # Without the camera it settles where the target is, and stays.
    np.testing.assert_allclose(est[t > 22.0], target[t > 22.0], atol=0.5)


def test_without_acceleration_the_filter_holds_the_measured_shoulder_and_restarts_after_a_gap():
    f = ShoulderFilter()
    f.predict(0.0, None)
    assert not f.started
    f.update(0.0, [1.0, 2.0, 3.0])
    for k in range(1, 50):
        f.predict(k / RATE_HZ, None)  # not known: the bias taken for it, no net acceleration
    np.testing.assert_allclose(f.position, [1.0, 2.0, 3.0])
    f.predict(5.0, np.zeros(3))  # a gap longer than max_step_s: the AHRS or the stream broke
    assert not f.started


def test_bad_settings_and_measurements_are_refused_or_skipped():
    with pytest.raises(ValueError, match="leak_rad_s"):
        ShoulderFilterSettings(leak_rad_s=0.0)
    with pytest.raises(ValueError, match="measurement"):
        track_shoulder(np.arange(3.0), np.zeros((3, 3)), [0.0], np.zeros((2, 3)))
    f = ShoulderFilter()
    f.update(0.0, [np.nan, 0.0, 0.0])
    assert not f.started


def test_the_posture_model_of_the_shoulder():
    nominal = {s: np.eye(3) for s in SEGMENTS}
    arm = ArmCalibration.nominal(nominal, ArmPrior())
    assert not arm.moves_shoulder
    np.testing.assert_array_equal(arm.shoulder_at(np.zeros((4, 3)), np.zeros((4, 3))), np.broadcast_to(arm.shoulder_mm, (4, 3)))
    gain = np.zeros((3, 6))
    gain[1, 0] = 100.0  # the trunk leans 100 mm along y per unit of the upper arm's x
    moving = ArmCalibration.from_dict({**arm.to_dict(), "trunk_gain": gain.tolist()})
    y_u = np.array([[0.5, 0.0, 0.0]])
    np.testing.assert_allclose(moving.shoulder_at(y_u, np.zeros((1, 3)))[0], arm.shoulder_mm + [0.0, 50.0, 0.0])
    with pytest.raises(ValueError, match="trunk_gain"):
        ArmCalibration.from_dict({**arm.to_dict(), "trunk_gain": [[1.0]]})


def test_a_swaying_trunks_arm_is_refitted_more_often_than_a_still_one():
    options = CalibrationOptions(imu_refit_s=5.0, imu_refit_max_s=30.0, imu_refit_trunk_s=10.0)
    still = ArmCalibration.nominal({s: np.eye(3) for s in SEGMENTS}, ArmPrior())
    gain = np.zeros((3, 6))
    gain[0, 0] = 50.0
    swaying = dataclasses.replace(still, trunk_gain=gain)

    def intervals(arm, n=5):
        out = [options.imu_refit_s]
        for _ in range(n):
            out.append(next_arm_refit_s(out[-1], arm, options))
        return out[1:]

    assert intervals(still) == [10.0, 20.0, 30.0, 30.0, 30.0]
    assert intervals(swaying) == [10.0, 10.0, 10.0, 10.0, 10.0]
    # A trunk found late: the interval comes down to the trunk's at the next refit.
    assert next_arm_refit_s(30.0, swaying, options) == 10.0
    with pytest.raises(ValueError, match="imu_refit_trunk_s"):
        CalibrationOptions(imu_refit_trunk_s=0.0)


# --------------------------------------------------------------------------- in the arm chain


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("shoulder") / "session.mcap"
    simulate_session(SessionConfig(duration_s=12.0, seed=7, user=1), path)
    return read_recording(path, on_disk=("depth",))


def _moving_chain(rec, gap_s, without_mag: bool) -> ImuChain:
    """An arm chain on the session's IMUs whose calibration lets the shoulder move (a tiny trunk gain), the
    upper-arm IMU's stream broken over ``gap_s`` and, ``without_mag``, its magnetometer missing."""
    chain = ImuChain(NoiseOptions(), ImuOptions(init_s=3.0), nominal_mountings(rec.metadata), "right")
    gain = np.zeros((3, 6))
    gain[0, 0] = 1e-3
    chain.adopt_arm(dataclasses.replace(chain.arm, calibrated=True, trunk_gain=gain), 0.0)
    for segment in SEGMENTS:
        s = rec[f"imu/{segment}"]
        t, gyro, accel, mag = s.timestamps, np.array(s["gyro"]), np.array(s["accel"]), np.array(s["mag"])
        keep = np.ones(len(t), bool)
        if segment == "upper_arm":
            keep = ~((t >= gap_s[0]) & (t < gap_s[1]))
            if without_mag:
                mag[:] = np.nan
        chain.filters[segment].push(t[keep], gyro[keep], accel[keep], mag[keep])
        if segment == "upper_arm":
            chain.take_upper_arm(t[keep], gyro[keep], accel[keep])
    return chain


@pytest.mark.parametrize("without_mag", [False, True])
def test_the_tracked_shoulder_restarts_with_the_upper_arm_imu(session, without_mag):
    gap = (7.0, 8.0)
    chain = _moving_chain(session, gap, without_mag)
    offset = np.array([3.0, -2.0, 4.0])  # what the camera sees, against the chain's wrist
    started, walk = {}, []
    for td in np.arange(4.0, 12.0, 1 / 30):
        reading = chain.chain_at(td)
        if reading.hand_confidence > 0 and reading.wrist_confidence > 0:
            chain.anchor(td, reading.hand_rotation, reading.wrist_mm + offset)
        pose = chain.pose(td)
        started[round(td, 3)] = chain.shoulder.started
        if pose is not None and np.isfinite(pose.wrist_sigma_mm):
            assert np.all(np.isfinite(pose.wrist_mm))
            walk.append(np.linalg.norm(pose.wrist_mm - reading.wrist_mm - offset))
    assert started[5.0] and started[11.5]  # tracking before the gap and again after it
    assert not all(v for k, v in started.items() if gap[1] <= k < gap[1] + 0.5)  # started afresh after it
    # The shoulder it tracks stays where the camera puts it (the arm's motion is the chain's).
    assert np.median(walk) < 5.0 and np.max(walk) < 30.0
