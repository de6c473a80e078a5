"""The IMU estimator: AHRS accuracy, gyro offset, magnetic rejection, self-calibration against the
simulator's truth, the occlusion target, and IMUs that drop out.  One seeded session (30 s visible,
10 s fully occluded) is simulated once for the module; the rest use single synthetic IMUs."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from handfusion.camera import CameraIntrinsics
from handfusion.hand.rotations import matrix_from_quaternion, matrix_from_rotvec, nearest_rotation, rotvec_from_matrix
from handfusion.io.recording import read_recording
from handfusion.sensors.imu import (
    NWU_TO_CAMERA,
    AhrsConfig,
    ArmCalibration,
    CalibrationError,
    DepthLabels,
    calibrate_arm,
    estimate_arm,
    estimate_orientations,
    fit_hard_iron,
    nominal_mountings,
    track_orientations,
    track_recording,
)
from handfusion.sensors.imu._geometry import rotation_angle, transpose
from handfusion.sensors.imu.evaluation import (
    TARGET_ORIENTATION_DEG,
    TARGET_WRIST_MM,
    depth_labels_from_truth,
    evaluate_recording,
    recording_user,
    simulate_occlusion_session,
    truth_at_depth,
)
from handfusion.sim.imu import ImuErrors, ImuNoise, MagneticDisturbance, simulate_imu

SEGMENTS = ("hand", "forearm", "upper_arm")
#: A sensor lying flat, z up (camera y is down).
FLAT = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = simulate_occlusion_session(
        tmp_path_factory.mktemp("imu") / "occlusion.mcap",
        seed=1,
        user=3,
        visible_s=30.0,
        intrinsics=CameraIntrinsics.sr300_like(160, 120),
    )  # the IMUs need no fine depth images
    recording = read_recording(path)
    return SimpleNamespace(path=path, recording=recording, tracks=track_recording(recording))


@pytest.fixture(scope="module")
def evaluation(session):
    return evaluate_recording(session.path, seed=1)


def moving_imu(seed=0, n=3000, rate=100.0, amplitude=(0.5, 0.6, 0.4), **kwargs):
    """A smoothly turning IMU at a fixed place: timestamps, sensor-to-camera truth, samples."""
    t = np.arange(n) / rate
    rv = np.stack([a * np.sin(2 * np.pi * f * t + p) for a, f, p in zip(amplitude, (0.2, 0.13, 0.31), (0.0, 1.0, 2.0))], axis=1)
    truth = matrix_from_rotvec(rv) @ FLAT
    samples = simulate_imu(t, truth, np.zeros((n, 3)), np.random.default_rng(seed), **kwargs)
    return t, truth, samples


def heading_deg(estimate_nwu, truth_camera):
    """``(n,)`` deg: the heading error, the error rotation's component about the vertical (camera y)."""
    error = (NWU_TO_CAMERA @ estimate_nwu) @ transpose(truth_camera)
    return np.degrees(rotvec_from_matrix(error)[:, 1])


# --------------------------------------------------------------------------- AHRS


def test_perfect_imu_gives_the_true_orientation_after_the_frame_conversion():
    t, truth, samples = moving_imu(noise=ImuNoise.none(), errors=ImuErrors.none())
    rotations = estimate_orientations(samples, t)
    assert rotations.shape == (len(t), 3, 3)
    err = np.degrees(rotation_angle(truth, NWU_TO_CAMERA @ rotations))[400:]
    # VQF trusts the gyro (3 s and 9 s time constants for the accelerometer and magnetometer), so
    # integrating the sampled rates leaves 0.5 deg here where imufusion's high gain leaves 0.3.
    assert err.mean() < 1.0 and err.max() < 1.5


def test_ahrs_on_a_simulated_session_is_within_a_few_degrees(session):
    truth = session.recording["truth/imu"]["orientation_wxyz"]
    for i, segment in enumerate(SEGMENTS):
        track = session.tracks[segment]
        ok = track.confidence > 0
        assert ok.mean() > 0.9 and not track.issues
        true_rot = matrix_from_quaternion(truth[:, i])
        est = NWU_TO_CAMERA @ track.rotations
        err = np.degrees(rotation_angle(true_rot, est))[ok]
        # Absolute: accelerometer and gyro offsets tilt each filter by a few degrees, which
        # couples into heading through the 60 deg inclination.
        assert err.mean() < 8.0, segment
        # What varies with time (the constant part is what calibration absorbs).
        error = est @ transpose(true_rot)
        constant = nearest_rotation(error[ok].sum(axis=0))
        varying = np.degrees(rotation_angle(constant, error))[ok]
        assert varying.mean() < 1.5 and np.percentile(varying, 95) < 3.0, segment


def test_without_the_hard_iron_fit_the_heading_is_far_off(session):
    stream = session.recording["imu/hand"]
    truth = matrix_from_quaternion(session.recording["truth/imu"]["orientation_wxyz"][:, 0])
    fitted = session.tracks["hand"]
    raw = track_orientations(stream, stream.timestamps, AhrsConfig(fit_hard_iron=False), "hand")
    ok = fitted.confidence > 0
    assert np.abs(heading_deg(raw.rotations, truth))[ok].mean() > 3 * np.abs(heading_deg(fitted.rotations, truth))[ok].mean()


def test_hard_iron_fit_recovers_the_offset_of_a_turning_imu():
    errors = ImuErrors(np.zeros(3), np.eye(3), np.zeros(3), np.eye(3), np.array([20.0, -12.0, 7.0]), np.eye(3))
    t, _, samples = moving_imu(noise=ImuNoise(), errors=errors)
    fit = fit_hard_iron(samples.gyro, samples.mag, t)
    assert fit.observable and np.linalg.norm(fit.offset - errors.hard_iron) < 1.5


def _clean_errors(hard_iron=(0.0, 0.0, 0.0)) -> ImuErrors:
    """Power-on errors with nothing but the magnetometer's hard iron (uT)."""
    return ImuErrors(np.zeros(3), np.eye(3), np.zeros(3), np.eye(3), np.asarray(hard_iron, float), np.eye(3))


def test_a_filter_started_in_a_disturbed_field_is_pulled_back_after_the_rejection_timeout():
    # A field 58 deg off in heading during the start-up (a magnet beside the desk), gone at 6 s: the
    # filter's heading then disagrees with the magnetometer by more than the rejection angle, so it is
    # ignored, until rejection_timeout_s (10 s) has passed and the filter is pulled back to it.
    start = MagneticDisturbance(0.0, 6.0, (40.0, 0.0, 0.0), ramp_s=0.0)
    t, truth, samples = moving_imu(seed=2, n=4000, noise=ImuNoise(), errors=_clean_errors(), disturbance=start)
    track = track_orientations(samples, t, AhrsConfig(method="imufusion", fit_hard_iron=False), "hand")
    heading = np.abs(heading_deg(track.rotations, truth))
    assert heading[(t > 2.0) & (t < 6.0)].mean() > 30.0  # it did start with the disturbed heading
    assert heading[t > 25.0].max() < 5.0  # 6 s + 10 s timeout + the pull: back well before 25 s


def test_the_hard_iron_fit_leaves_a_calibrated_magnetometer_as_it_is():
    t, truth, samples = moving_imu(seed=4, noise=ImuNoise(), errors=_clean_errors())
    fit = fit_hard_iron(samples.gyro, samples.mag, t)
    assert fit.observable and not fit.accepted and "within what the fit finds" in fit.reason
    assert np.array_equal(fit.correction, np.zeros(3))
    with_fit = track_orientations(samples, t, AhrsConfig(), "hand")
    without = track_orientations(samples, t, AhrsConfig(fit_hard_iron=False), "hand")
    assert np.array_equal(with_fit.rotations, without.rotations)
    assert any("not applied" in m for m in with_fit.issues)


def test_the_hard_iron_fit_refuses_a_magnet_that_comes_and_goes():
    # A magnet clipped to the sensor for 12 of 30 s: a sensor-frame offset the lagged pairs see,
    # but no constant one, so the field is no consistent sphere with any single offset.
    t, truth, samples = moving_imu(seed=5, noise=ImuNoise(), errors=_clean_errors())
    on = ((t > 8.0) & (t < 20.0))[:, None]
    mag = samples.mag + on * np.array([0.0, 10.0, 45.0])
    fit = fit_hard_iron(samples.gyro, mag, t)
    assert not fit.accepted and np.array_equal(fit.correction, np.zeros(3))


def test_the_hard_iron_fit_must_agree_with_a_known_field_magnitude():
    t, _, samples = moving_imu(seed=0, noise=ImuNoise(), errors=_clean_errors((20.0, -12.0, 7.0)))
    assert fit_hard_iron(samples.gyro, samples.mag, t).accepted  # the simulator's field: 50 uT
    wrong = fit_hard_iron(samples.gyro, samples.mag, t, field_ut=30.0)
    assert not wrong.accepted and "outside 24-36 uT" in wrong.reason


def test_a_restart_in_a_disturbed_field_never_holds_a_wrong_heading_at_full_confidence():
    # A magnet near the arm from 12 to 35 s, and a 0.5 s gap at 20 s: the filter restarts inside the
    # disturbed field and takes its heading afresh from it (34 deg off).  It tells the field from the
    # one it started in (magnitude and dip), so the heading is doubtful, and stays so after the magnet
    # has gone until it has turned back to the magnetometer's.
    magnet = MagneticDisturbance(12.0, 35.0, (30.0, 0.0, 20.0))
    t, truth, samples = moving_imu(seed=6, n=4000, noise=ImuNoise(), errors=_clean_errors(), disturbance=magnet)
    keep = (t < 20.0) | (t > 20.5)
    cut = {k: getattr(samples, k)[keep] for k in ("gyro", "accel", "mag")}
    for config in (AhrsConfig(fit_hard_iron=False), AhrsConfig()):
        track = track_orientations(cut, t[keep], config, "forearm")
        heading = np.abs(heading_deg(track.rotations, truth[keep]))
        after = t[keep] > 20.5
        assert heading[after & (t[keep] < 35.0)].mean() > 20.0  # the restart did take the magnet's heading
        assert track.confidence[after].max() <= 0.5
        assert np.all(heading[track.confidence == 1.0] < 5.0)
        assert any("restarted" in m for m in track.issues) and any("magnetometer rejected" in m for m in track.issues)


def test_a_missing_magnetometer_degrades_to_6d_at_half_confidence():
    t, truth, samples = moving_imu(seed=7, noise=ImuNoise(), errors=_clean_errors())
    no_mag = {"gyro": samples.gyro, "accel": samples.accel, "mag": np.full_like(samples.mag, np.nan)}
    for method in ("vqf", "imufusion"):
        track = track_orientations(no_mag, t, AhrsConfig(method=method), "hand")
        settled = t > 5.0
        assert np.all(track.confidence[settled] == 0.5) and np.isfinite(track.rotations).all()
        assert any("magnetometer missing on 3000 samples" in m for m in track.issues)
        # Inclination is still right: the direction down (camera y) in the sensor's axes is the truth's.
        up = (NWU_TO_CAMERA @ track.rotations)[settled][:, 1]
        assert np.degrees(np.arccos(np.clip(np.einsum("ni,ni->n", up, truth[settled][:, 1]), -1, 1))).max() < 3.0


def test_a_static_gyro_offset_does_not_make_the_heading_drift():
    n = 3000  # 30 s at 100 Hz
    t = np.arange(n) / 100.0
    truth = np.tile(FLAT, (n, 1, 1))
    bias = np.radians([1.0, -1.0, 1.0])  # twice the simulator's spread, on every axis
    errors = ImuErrors(bias, np.eye(3), np.zeros(3), np.eye(3), np.zeros(3), np.eye(3))
    samples = simulate_imu(t, truth, np.zeros((n, 3)), np.random.default_rng(3), ImuNoise(), errors=errors)
    gyro_only = AhrsConfig(use_magnetometer=False)  # the hard case: nothing but the gyro holds the heading
    held = heading_deg(track_orientations(samples, t, gyro_only).rotations, truth)
    free = heading_deg(track_orientations(samples, t, AhrsConfig(use_magnetometer=False, gyro_offset=False)).rotations, truth)
    assert abs(held[-1] - held[300]) < 1.0  # imufusion's offset estimate, from 3 s to 30 s
    assert abs(free[-1] - free[300]) > 10.0  # without it: 1 deg/s about the vertical
    track = track_orientations(samples, t)
    assert np.abs(heading_deg(track.rotations, truth)[300:]).max() < 2.0
    assert np.allclose(track.gyro_offset, bias, atol=math.radians(0.1))


def test_a_magnetic_disturbance_barely_turns_the_heading():
    disturbance = MagneticDisturbance(12.0, 20.0, (25.0, -15.0, 10.0))  # a phone held for 8 s
    for seed in range(4):
        t, truth, samples = moving_imu(seed=seed, noise=ImuNoise(), disturbance=disturbance)
        _, _, clean = moving_imu(seed=seed, noise=ImuNoise())  # the same noise draws without the phone
        during = (t > 12.0) & (t < 20.0)
        for config in (AhrsConfig(), AhrsConfig(magnetic_rejection_deg=0.0)):
            track = track_orientations(samples, t, config, "hand")
            heading = heading_deg(track.rotations, truth)
            # Against the same filter without the phone, so that only the disturbance's effect counts.
            change = np.abs(heading - heading_deg(track_orientations(clean, t, config, "hand").rotations, truth))[during].max()
            if config.magnetic_rejection_deg == 0:
                assert change > 10.0  # rejection off: the disturbance swings the heading
            else:
                # The gyro holds it: 1.9-4.0 deg at most over these seeds (imufusion: 1.4-6.2), part of it
                # the hard-iron fit's, which sees the disturbance too.
                assert change < 5.0, seed
                assert any("magnetometer rejected" in m for m in track.issues)


def test_bad_sample_arrays_raise_clear_errors():
    t = np.arange(10) / 100.0
    with pytest.raises(ValueError, match="mag"):
        track_orientations({"gyro": np.zeros((10, 3)), "accel": np.zeros((10, 3))}, t)
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        track_orientations({"gyro": np.zeros((10, 2)), "accel": np.zeros((10, 3)), "mag": np.zeros((10, 3))}, t)
    with pytest.raises(ValueError, match="increase"):
        track_orientations({k: np.zeros((10, 3)) for k in ("gyro", "accel", "mag")}, t[::-1])


# --------------------------------------------------------------------------- calibration


def test_calibration_recovers_the_true_mountings(evaluation):
    errors = evaluation.mounting_error_deg
    assert errors["hand"] < 2.0  # hand-eye against the depth hand frame
    assert errors["forearm"] < 3.0 and errors["upper_arm"] < 3.0  # through the arm chain and joint constraints


def test_calibration_recovers_arm_lengths_and_shoulder(evaluation):
    assert abs(evaluation.upper_arm_error_mm) < 12.0
    assert abs(evaluation.forearm_error_mm) < 12.0
    assert evaluation.shoulder_error_mm < 15.0
    report = evaluation.calibration.report
    assert report["wrist_rms_mm"] < 11.0  # the labels' own noise is 8.7 mm RMS


def test_occlusion_target_is_met_after_calibration(evaluation):
    calibrated = evaluation.errors["calibrated"]
    assert evaluation.occluded_s > 9.5
    assert calibrated.orientation_deg.mean() <= TARGET_ORIENTATION_DEG
    assert calibrated.wrist_mm.mean() <= TARGET_WRIST_MM
    assert np.percentile(calibrated.orientation_deg, 95) <= TARGET_ORIENTATION_DEG
    assert np.percentile(calibrated.wrist_mm, 95) <= TARGET_WRIST_MM
    assert calibrated.meets_targets()
    assert evaluation.errors["nominal"].wrist_mm.mean() > calibrated.wrist_mm.mean()


def test_calibration_finds_an_arbitrary_camera_heading_and_tilt(session):
    rec = session.recording
    truth = truth_at_depth(rec)
    labels = depth_labels_from_truth(truth, np.random.default_rng(2)).select(truth.period == "visible")
    camera = matrix_from_rotvec([0.0, math.radians(-50.0), 0.0]) @ matrix_from_rotvec([math.radians(12.0), 0.0, 0.0])
    turned = DepthLabels(labels.timestamps, camera @ labels.hand_rotation, labels.wrist_mm @ camera.T, labels.confidence)
    user = recording_user(rec)
    straight = calibrate_arm(session.tracks, labels, nominal_mountings(rec.metadata), model=user.hand_model())
    calibration = calibrate_arm(session.tracks, turned, nominal_mountings(rec.metadata), model=user.hand_model())
    # The camera turned 50 deg about its vertical and tilted 12 deg: the same arm, seen from elsewhere.
    assert math.degrees(rotation_angle(calibration.earth_to_camera, camera @ straight.earth_to_camera)) < 0.5
    for s in SEGMENTS:
        assert math.degrees(rotation_angle(calibration.mountings[s], straight.mountings[s])) < 1.0, s
    assert np.linalg.norm(calibration.shoulder_mm - camera @ straight.shoulder_mm) < 5.0
    assert abs(calibration.upper_arm_mm - straight.upper_arm_mm) < 3.0 and abs(calibration.forearm_mm - straight.forearm_mm) < 3.0


def test_calibration_round_trips_through_json(evaluation):
    calibration = evaluation.calibration
    back = ArmCalibration.from_dict(calibration.to_dict())
    for s in SEGMENTS:
        assert np.allclose(back.mountings[s], calibration.mountings[s])
        assert np.allclose(back.imu_to_camera(s), calibration.imu_to_camera(s))
    assert back.upper_arm_mm == calibration.upper_arm_mm and np.allclose(back.shoulder_mm, calibration.shoulder_mm)


def test_calibration_refuses_too_few_frames(session):
    truth = truth_at_depth(session.recording)
    labels = depth_labels_from_truth(truth, np.random.default_rng(0)).select(truth.timestamps < 4.0)  # mostly start-up
    with pytest.raises(CalibrationError, match="confident depth frames"):
        calibrate_arm(session.tracks, labels, nominal_mountings(session.recording.metadata))


# --------------------------------------------------------------------------- IMUs that drop out


def _damaged(stream, keep=None, nan=None):
    """``stream``'s samples with rows ``nan`` set to NaN and only rows ``keep`` kept."""
    fields = {k: np.array(stream[k], float) for k in ("gyro", "accel", "mag")}
    t = np.array(stream.timestamps, float)
    if nan is not None:
        for v in fields.values():
            v[nan] = np.nan
    if keep is not None:
        fields = {k: v[keep] for k, v in fields.items()}
        t = t[keep]
    return fields, t


def test_a_disconnected_imu_is_named_and_gets_confidence_zero(session):
    rec = session.recording
    t_imu = rec["imu/hand"].timestamps
    tracks = dict(session.tracks)
    # Forearm: NaN samples for 2 s, then a 3 s gap; upper arm: the stream stops at 25 s.
    samples, t = _damaged(rec["imu/forearm"], keep=(t_imu < 18.0) | (t_imu >= 21.0), nan=(t_imu >= 10.0) & (t_imu < 12.0))
    tracks["forearm"] = track_orientations(samples, t, name="forearm")
    samples, t = _damaged(rec["imu/upper_arm"], keep=t_imu < 25.0)
    tracks["upper_arm"] = track_orientations(samples, t, name="upper_arm")

    calibration = calibrate_arm(
        tracks,
        depth_labels_from_truth(truth_at_depth(rec), np.random.default_rng(0)).select(truth_at_depth(rec).period == "visible"),
        nominal_mountings(rec.metadata),
        model=recording_user(rec).hand_model(),
    )
    query = np.arange(0.0, 40.0, 1 / 30)
    arm = estimate_arm(tracks, calibration, query)
    text = "\n".join(arm.issues)
    assert "forearm IMU" in text and "invalid samples" in text and "gap of" in text
    assert "upper_arm IMU: stream ends at 24.99 s" in text
    for a, b in ((10.05, 11.95), (18.05, 20.95), (25.1, 40.0)):
        span = (query > a) & (query < b)
        assert np.all(arm.wrist_confidence[span] == 0), (a, b)
    assert np.all(arm.upper_arm_confidence[query > 25.1] == 0)
    assert np.all(arm.hand_confidence[query > 3.1] == 1)  # the hand IMU is fine
    assert np.all(arm.wrist_confidence[(query > 4.0) & (query < 9.5)] == 1)
    for values in (arm.wrist_mm, arm.elbow_mm, arm.hand_rotation, arm.forearm_rotation, arm.upper_arm_rotation):
        assert np.all(np.isfinite(values))


def test_a_missing_imu_stream_is_named_and_nothing_crashes(session):
    tracks = {"hand": session.tracks["hand"]}  # forearm and upper arm never connected
    rec = session.recording
    truth = truth_at_depth(rec)
    labels = depth_labels_from_truth(truth, np.random.default_rng(0)).select(truth.period == "visible")
    calibration = calibrate_arm(tracks, labels, nominal_mountings(rec.metadata))
    assert any("arm not calibrated" in m for m in calibration.issues)
    arm = estimate_arm(tracks, calibration, truth.timestamps, anchor=labels)
    assert np.all(arm.wrist_confidence == 0) and np.all(np.isfinite(arm.wrist_mm))
    assert any("forearm IMU" in m for m in arm.issues) and any("upper_arm IMU" in m for m in arm.issues)
    assert arm.hand_confidence[truth.timestamps > 3.1].min() == 1
    empty = track_orientations({k: np.zeros((0, 3)) for k in ("gyro", "accel", "mag")}, np.zeros(0), name="hand")
    assert empty.at(np.array([1.0]))[1][0] == 0 and "hand IMU: no samples" in empty.issues[0]
    nan = track_orientations({k: np.full((50, 3), np.nan) for k in ("gyro", "accel", "mag")}, np.arange(50) / 100.0, name="hand")
    assert np.all(nan.at(np.arange(50) / 100.0)[1] == 0) and "invalid" in nan.issues[0]


def test_depth_labels_check_their_shapes():
    with pytest.raises(ValueError, match="wrist_mm"):
        DepthLabels(np.zeros(3), np.tile(np.eye(3), (3, 1, 1)), np.zeros((2, 3)), np.ones(3))


def test_a_real_hard_iron_is_kept_where_the_motion_hardly_changes_the_field_s_magnitude():
    # The sensor turns about the offset's own axis: |B + h| stays as constant as |B| (the magnetometer's
    # noise), so the raw magnitude cannot tell the 17 uT offset; the gate must not refuse it for that.
    from handfusion.sensors.imu.hard_iron import HardIronFit, _gate_hard_iron

    rng = np.random.default_rng(0)
    angle = np.linspace(0.0, 6.0, 1000)
    field = np.stack([np.full(1000, 25.0), 43.3 * np.cos(angle), 43.3 * np.sin(angle)], axis=1)  # 50 uT, turning about x
    offset = np.array([17.0, 0.0, 0.0])
    mag = field + offset + rng.normal(0.0, 0.4, (1000, 3))
    gated = _gate_hard_iron(HardIronFit(offset, 0.5, 500, True), mag, None)
    assert gated.accepted and abs(gated.spread_after - gated.spread_before) < 0.002


@pytest.mark.parametrize("spacing_s", [1e-190, 1e3])
def test_timestamps_spaced_far_outside_an_imus_rates_give_a_finite_track(spacing_s):
    # A median spacing of 1e-190 s once sized the AHRS's windows for 1e190 Hz (an overflow); the
    # filter runs at the nearer end of the periods it supports and the track stays finite.
    n = 50
    t = np.arange(n) * spacing_s
    samples = SimpleNamespace(
        gyro=np.zeros((n, 3)), accel=np.tile([0.0, 0.0, 9.81], (n, 1)), mag=np.tile([20.0, 0.0, -40.0], (n, 1))
    )
    track = track_orientations(samples, t)
    assert np.all(np.isfinite(track.rotations))
    rot, _ = track.at(t)
    assert np.all(np.isfinite(rot))
