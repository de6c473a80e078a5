"""The fusion rules, the One-Euro filter and the tracker (streaming against batch, hand-over, availability)."""

import dataclasses
import json
import math
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from handfusion import conventions as cv
from handfusion.eval.sessions import joint_jitter
from handfusion.fusion.batch import track_recording
from handfusion.fusion.filters import OneEuroFilter, OneEuroSettings
from handfusion.fusion.merge import (
    blend_rotations,
    dof_confidence_from_joints,
    gated_sigma,
    inverse_variance_merge,
    palm_joints_in_frame,
    rigid_palm_fit,
    wrist_given_rotation,
)
from handfusion.fusion.options import CalibrationOptions, GateOptions, ImuOptions, SmoothingOptions, TimingOptions, TrackerOptions
from handfusion.fusion.poses import METHODS, FusedTrack
from handfusion.fusion.tracker import Tracker
from handfusion.hand.model import default_hand
from handfusion.hand.rotations import matrix_from_rotvec, rotvec_from_matrix
from handfusion.io.recording import read_recording
from handfusion.sensors.depth.estimator import DepthPose, DepthPoseSequence
from handfusion.sensors.glove.model import GloveModel
from handfusion.sim.session import SessionConfig, simulate_session

from conftest import dofs_within_limits, unit_poses

finite = st.floats(-3.0, 3.0, allow_nan=False)


# --------------------------------------------------------------------------- merge rules


@given(arrays(float, (2, 7), elements=finite), arrays(float, (2, 7), elements=st.floats(0.01, 2.0)))
def test_inverse_variance_merge_lies_between_and_is_sharper(values, sigmas):
    merged, sigma, share = inverse_variance_merge(values, sigmas)
    assert np.all(merged >= values.min(0) - 1e-12) and np.all(merged <= values.max(0) + 1e-12)
    assert np.all(sigma <= sigmas.min(0) + 1e-12)
    np.testing.assert_allclose(share.sum(0), 1.0)
    w = 1 / sigmas**2
    np.testing.assert_allclose(merged, (w * values).sum(0) / w.sum(0), atol=1e-12)  # the textbook formula


def test_inverse_variance_merge_ignores_missing_estimates():
    merged, sigma, share = inverse_variance_merge(
        [[1.0, np.nan, np.nan], [2.0, 3.0, np.nan]], [[np.inf, 1.0, 1.0], [0.5, 0.5, 1.0]]
    )
    np.testing.assert_allclose(merged[:2], [2.0, 3.0])
    assert np.isnan(merged[2]) and sigma[2] == np.inf and np.all(share[:, 2] == 0)
    np.testing.assert_allclose(share[:, 0], [0.0, 1.0])


@given(st.floats(0.01, 1.0), st.floats(0.01, 1.0), st.floats(1.0, 5.0))
def test_a_gated_estimate_has_a_bounded_pull_that_falls_as_it_contradicts_more(sigma, other, k):
    joint = math.hypot(sigma, other)
    turn = k * joint * other / sigma  # where the pull of a gated estimate peaks
    residual = np.linspace(0.0, max(40.0 * joint, 8.0 * turn), 2000)  # the checked estimate's value; the other is at 0
    gated = gated_sigma(np.full_like(residual, sigma), residual, other, k)
    merged, _, _ = inverse_variance_merge(
        np.stack([residual, np.zeros_like(residual)]), np.stack([gated, np.full_like(residual, other)])
    )
    inside = residual <= k * joint
    np.testing.assert_array_equal(gated[inside], sigma)  # agreement: the plain merge
    np.testing.assert_allclose(gated[~inside], sigma * residual[~inside] / (k * joint))
    bound = max(k * joint * other**2 / joint**2, turn / 2.0)  # the plain pull at the gate, the gated one's peak
    assert np.all(merged <= bound * (1 + 1e-9))
    far = residual > max(turn, k * joint)
    assert np.all(np.diff(merged[far]) <= 1e-12)  # beyond its peak the pull falls ...
    assert merged[-1] <= 0.25 * bound * (1 + 1e-9)  # ... towards nothing


def test_gating_leaves_missing_estimates_alone():
    out = gated_sigma([1.0, np.inf, 1.0], [np.nan, 5.0, np.inf], [1.0, 1.0, 1.0], 3.0)
    np.testing.assert_array_equal(out, [1.0, np.inf, 1.0])


@settings(max_examples=30, deadline=None)
@given(
    arrays(float, (3,), elements=st.floats(-2.0, 2.0)),
    arrays(float, (3,), elements=st.floats(-300.0, 300.0)),
    st.floats(0.8, 1.3),
)
def test_rigid_palm_fit_recovers_a_hand_frame(rotvec, wrist, size):
    base = default_hand("right", length_mm=190.0 * size).rest_joints[cv.PALM_JOINTS[1:]]
    rot = matrix_from_rotvec(rotvec)
    observed = palm_joints_in_frame(rot, wrist, base)
    fit_rot, fit_wrist, rms = rigid_palm_fit(observed, base)
    np.testing.assert_allclose(fit_rot, rot, atol=1e-8)
    np.testing.assert_allclose(fit_wrist, wrist, atol=1e-6)
    assert rms < 1e-6


def test_a_misplaced_palm_joint_moves_neither_fit_much():
    base = default_hand("right").rest_joints[cv.PALM_JOINTS[1:]]
    rot, wrist = matrix_from_rotvec([0.4, -0.3, 2.0]), np.array([30.0, -20.0, 450.0])
    observed = palm_joints_in_frame(rot, wrist, base)
    observed[0] += [0.0, 25.0, 10.0]  # the wrist joint hidden by a sleeve, 27 mm off
    assert np.linalg.norm(wrist_given_rotation(observed, base, rot) - wrist) < 3.0  # a plain mean: 4.5 mm
    fit_rot, fit_wrist, _ = rigid_palm_fit(observed, base)
    plain_rot, _, _ = rigid_palm_fit(observed, base, robust_mm=None)
    angle = lambda r: np.degrees(np.linalg.norm(rotvec_from_matrix(r.T @ rot)))  # noqa: E731
    assert angle(fit_rot) < angle(plain_rot)


def test_blend_rotations_goes_along_the_geodesic():
    a, b = np.eye(3), matrix_from_rotvec([0.0, 0.0, 1.2])
    np.testing.assert_allclose(blend_rotations(a, b, 0.0), a, atol=1e-12)
    np.testing.assert_allclose(blend_rotations(a, b, 1.0), b, atol=1e-12)
    np.testing.assert_allclose(blend_rotations(a, b, 0.25), matrix_from_rotvec([0.0, 0.0, 0.3]), atol=1e-12)


def test_a_doubtful_fingertip_lowers_only_its_distal_flexion():
    conf = np.ones(cv.N_HD_JOINTS)
    conf[cv.FINGER_CHAINS[1, 3]] = 0.2  # the index tip
    dof = dof_confidence_from_joints(conf)
    assert dof[cv.FLEXION[1, 2]] == pytest.approx(0.2)
    others = np.delete(np.arange(cv.N_DOF), [cv.FLEXION[1, 2], *cv.WRIST_DOFS])
    assert np.all(dof[others] == 1.0)


# --------------------------------------------------------------------------- One-Euro


def test_one_euro_keeps_a_constant_and_lags_a_ramp_by_at_most_one_frame():
    f = OneEuroFilter(OneEuroSettings(min_cutoff_hz=10.0, beta=0.0))
    t = np.arange(240) / 60.0
    out = np.array([f(ti, [5.0]) for ti in t])
    np.testing.assert_allclose(out, 5.0)
    f.reset()
    speed = 0.3  # rad/s: a slow finger
    out = np.array([f(ti, [speed * ti]) for ti in t])[:, 0]
    lag_s = (speed * t[-1] - out[-1]) / speed
    assert 0 < lag_s <= 1.0 / 60.0
    assert lag_s == pytest.approx(OneEuroSettings(min_cutoff_hz=10.0).max_delay_s, rel=0.25)


def test_one_euro_smooths_jitter():
    rng = np.random.default_rng(0)
    f = OneEuroFilter(OneEuroSettings(min_cutoff_hz=10.0, beta=0.0))
    noise = rng.normal(0, 1.0, 2000)
    out = np.array([f(k / 60.0, [x]) for k, x in enumerate(noise)])[:, 0]
    assert out[100:].std() < 0.75 * noise[100:].std()


@settings(max_examples=40, deadline=None)
@given(unit_poses, st.integers(0, len(cv.ARTICULATION) - 1), st.floats(-0.3, 0.3))
def test_glove_labels_count_less_where_the_fit_bent_the_networks_angle(unit, dof, bend):
    from types import SimpleNamespace

    from handfusion.fusion.depth_observations import GLOVE_LABEL_AGREEMENT_RAD as a
    from handfusion.fusion.depth_observations import glove_labels
    from handfusion.hand.kinematics import forward_kinematics

    hand = default_hand()
    # Inside the limits, so that the bent pose's angles are the bent DOFs.
    dofs = dofs_within_limits(0.1 + 0.8 * unit)
    bent = dofs.copy()
    bent[0, cv.ARTICULATION[dof]] += bend  # the fit bent one DOF of the first frame
    network, fitted = forward_kinematics(dofs, hand).joints, forward_kinematics(bent, hand).joints
    dof_conf = np.random.default_rng(dof).uniform(0.5, 1.0, (len(dofs), cv.N_DOF))
    observations = [
        SimpleNamespace(pose=DepthPose(f, np.ones(cv.N_HD_JOINTS), True, network_joints=n), dof_confidence=c)
        for n, f, c in zip(network, fitted, dof_conf)
    ]
    labels, conf = glove_labels(observations, hand)
    np.testing.assert_allclose(labels, bent[:, cv.ARTICULATION], atol=1e-9)
    expected = dof_conf[:, cv.ARTICULATION].copy()
    expected[0, dof] /= 1.0 + (max(abs(bend) - a, 0.0) / a) ** 2
    np.testing.assert_allclose(conf, expected, atol=1e-6)


# --------------------------------------------------------------------------- the tracker


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("fusion") / "session.mcap"
    simulate_session(SessionConfig(duration_s=14.0, seed=5, user=2), path)
    return read_recording(path)


def stand_in_depth(rec, seed=0, sd_mm=6.0) -> DepthPoseSequence:
    """Depth-network-like poses: the truth plus noise, confident where the joints are visible."""
    truth = rec["truth/depth"]
    rng = np.random.default_rng(seed)
    visible = np.asarray(truth["visibility"], bool)
    joints = np.asarray(truth["joints"], float) + rng.normal(0.0, sd_mm, truth["joints"].shape)
    found = visible.mean(axis=1) > 0.4
    joints[~found] = np.nan
    conf = np.where(found[:, None], np.where(visible, 0.9, 0.15), 0.0)
    return DepthPoseSequence(joints, conf, found, np.zeros(len(found)))


FAST = TrackerOptions(imu=ImuOptions(init_s=3.0), calibration=CalibrationOptions(imu_refit_s=2.0))


@pytest.fixture(scope="module")
def batch(session):
    return track_recording(session, depth_poses=stand_in_depth(session), options=FAST)


def _samples(rec, depth):
    """Every sample as (arrival time, stream, payload): 0-15 ms after its timestamp, each stream in order."""
    rng = np.random.default_rng(1)
    out = []

    def arrivals(stamps):
        return np.maximum.accumulate(np.asarray(stamps) + rng.uniform(0, 0.015, len(stamps)))

    g = rec["glove"]
    for i, (t, a) in enumerate(zip(g.timestamps, arrivals(g.timestamps))):
        out.append((a, "glove", (t, g["readings"][i])))
    stamps = rec["truth/depth"].timestamps
    for i, (t, a) in enumerate(zip(stamps, arrivals(stamps))):
        out.append((a, "depth", (t, depth.pose(i))))
    for seg in ("hand", "forearm", "upper_arm"):
        s = rec[f"imu/{seg}"]
        # IMUs deliver in packets of 1-6 samples.
        ends = np.cumsum(rng.integers(1, 7, len(s)))
        ends = np.append(ends[ends < len(s)], len(s))
        for start, stop, a in zip(np.concatenate([[0], ends[:-1]]), ends, arrivals(s.timestamps[ends - 1])):
            sl = slice(int(start), int(stop))
            out.append((a, seg, (s.timestamps[sl], s["gyro"][sl], s["accel"][sl], s["mag"][sl])))
    out.sort(key=lambda e: e[0])
    return out


def _track(
    rec, depth_pose=lambda t, pose: pose, imu_until_s=np.inf, imu_gap_s=(np.inf, np.inf), depth=None, options=FAST, **kwargs
) -> tuple[Tracker, FusedTrack]:
    """Stream a session through a tracker as the devices deliver it (:func:`_samples`); ``depth_pose``
    may alter each depth pose, IMU packets starting at or after ``imu_until_s``, or within ``imu_gap_s``
    (start, stop), never arrive; ``depth``: the depth poses (default :func:`stand_in_depth`); other
    keyword arguments go to the :class:`Tracker`."""
    tracker = Tracker.for_recording(rec, options=options, **kwargs)
    poses = []
    for _, kind, payload in _samples(rec, stand_in_depth(rec) if depth is None else depth):
        if kind == "glove":
            poses += tracker.push_glove(*payload)
        elif kind == "depth":
            poses += tracker.push_depth(payload[0], pose=depth_pose(*payload))
        elif payload[0][0] < imu_until_s and not imu_gap_s[0] <= payload[0][0] < imu_gap_s[1]:
            poses += tracker.push_imu(kind, *payload)
    return tracker, FusedTrack.from_poses(poses + tracker.finish())


def test_streaming_gives_the_batch_result(session, batch):
    tracker, stream = _track(session)
    assert tracker.late_samples == 0
    np.testing.assert_array_equal(stream.timestamps, batch.timestamps)
    np.testing.assert_allclose(stream.joints, batch.joints, atol=1e-9)
    np.testing.assert_allclose(stream.dofs, batch.dofs, atol=1e-9)
    np.testing.assert_allclose(stream.shares, batch.shares, atol=1e-12)


@pytest.mark.slow
def test_streaming_gives_the_batch_result_with_a_per_wear_normalised_glove(session):
    # The wear normaliser's first measurement (10 s in) and the label fit change what the ticks
    # read; a glove running ahead of the ticks must not change when.
    model = GloveModel.default(normalised=True)
    batch = track_recording(session, depth_poses=stand_in_depth(session), options=FAST, glove_model=model)
    tracker, stream = _track(session, glove_model=model)
    assert tracker.wear_normaliser is not None and tracker.wear_normaliser.measured_on_wear
    np.testing.assert_array_equal(stream.timestamps, batch.timestamps)
    np.testing.assert_allclose(stream.joints, batch.joints, atol=1e-9)
    np.testing.assert_allclose(stream.dofs, batch.dofs, atol=1e-9)
    # Until the wear is measured the glove is read through the shipped model on raw readings.
    raw = GloveModel.default().predict(session["glove"]["readings"][:60]).angles
    first = batch.methods["glove_calibrated"][0][:30, cv.ARTICULATION]
    glove_t = session["glove"].timestamps[:60]
    at = np.searchsorted(glove_t, batch.timestamps[:30] + 1e-9) - 1
    np.testing.assert_allclose(first, raw[at], atol=1e-5)  # (float32 weights, one frame against a batch)


def test_fused_pose_is_accurate_and_uses_every_modality(session, batch):
    truth = session["truth/glove"]
    idx = np.clip(np.searchsorted(truth.timestamps, batch.timestamps), 0, len(truth) - 1)
    err = np.linalg.norm(batch.joints - truth["joints"][idx], axis=-1).mean(axis=1)
    depth_err = np.nanmean(np.linalg.norm(stand_in_depth(session).joints - session["truth/depth"]["joints"], axis=-1))
    visible = batch.shares[:, 0] > 0.2
    # Glove angles and the rigid palm beat per-joint noise of 6 mm per axis (10 mm in 3D).
    assert err[visible].mean() < depth_err
    assert np.all(np.isfinite(batch.joints))
    assert batch.shares[:, 1].mean() > 0.3 and batch.shares[:, 2].max() > 0.2  # glove and IMU took part
    np.testing.assert_allclose(batch.shares.sum(axis=1), 1.0)
    assert set(batch.methods) == set(METHODS)
    # Angles from the glove are always there; positions from the depth only where a hand was found.
    assert np.isfinite(batch.methods["glove"][0][:, cv.ARTICULATION]).all()


def test_no_jumps_when_the_camera_loses_the_hand(session, batch):
    # Per-tick motion of the fused wrist stays within what a hand does at 60 Hz (2 m/s: 33 mm).
    step = np.linalg.norm(np.diff(batch.dofs[:, :3], axis=0), axis=1)
    assert step.max() < 33.0
    truth_step = np.linalg.norm(np.diff(session["truth/glove"]["dofs"][:, :3], axis=0), axis=1)
    assert np.percentile(step, 99) < 3 * np.percentile(truth_step, 99) + 2.0


def test_the_glove_unplugged_and_the_imus_lost_keep_the_tracker_going(session):
    tracker = Tracker.for_recording(session, options=FAST)
    depth = stand_in_depth(session)
    g = session["glove"]
    poses = []
    for i, t in enumerate(session["truth/depth"].timestamps):
        for k in np.flatnonzero((g.timestamps <= t) & (g.timestamps > t - 1 / 30 - 1e-9)):
            if g.timestamps[k] < 6.0:  # unplugged after 6 s
                poses += tracker.push_glove(g.timestamps[k], g["readings"][k])
        poses += tracker.push_depth(t, pose=DepthPose(depth.joints[i], depth.confidence[i], bool(depth.hand_found[i])))
    poses += tracker.finish()
    track = FusedTrack.from_poses(poses)
    assert len(track) > 0.95 * 14 * 60 and np.all(np.isfinite(track.joints))
    late = track.timestamps > 7.0
    assert np.all(track.shares[late, 1] == 0)  # no glove any more
    assert np.all(track.shares[late, 2] == 0)  # no IMU was ever pushed
    found = late & (track.shares[:, 0] > 0)
    assert found.any()


def test_tracker_options_are_checked_and_name_the_field():
    with pytest.raises(ValueError, match=r"TrackerOptions\.timing\.output_hz must be a positive number, got 0"):
        TimingOptions(output_hz=0)
    with pytest.raises(ValueError, match=r"TrackerOptions\.calibration\.glove must be one of"):
        CalibrationOptions(glove="sometimes")
    with pytest.raises(ValueError, match=r"TrackerOptions\.gates\.dof_gate_sigmas"):
        GateOptions(dof_gate_sigmas=-1.0)
    with pytest.raises(ValueError, match=r"TrackerOptions\.gates\.label_confidence must be a number in \[0, 1\]"):
        GateOptions(label_confidence=1.5)
    with pytest.raises(ValueError, match=r"TrackerOptions\.search_every must be an integer >= 1"):
        TrackerOptions(search_every=0)
    with pytest.raises(ValueError, match=r"TrackerOptions\.timing must be a TimingOptions"):
        TrackerOptions(timing={"output_hz": 30.0})
    with pytest.raises(ValueError, match=r"TrackerOptions\.calibration\.background must be True or False"):
        CalibrationOptions(background="yes")
    with pytest.raises(ValueError, match="segment"):
        Tracker().push_imu("elbow", 0.0, np.zeros(3), np.zeros(3), np.zeros(3))


def test_out_of_order_samples_are_dropped_and_named():
    tracker = Tracker()
    tracker.push_glove(1.0, np.full(44, 10.0))
    tracker.push_glove(0.5, np.full(44, 10.0))
    assert tracker.late_samples == 1
    assert any("glove" in i and "order" in i for i in tracker.issues)
    assert math.isfinite(tracker.finish()[0].dofs[cv.ARTICULATION][0])


def test_a_packet_with_infinite_times_is_dropped_without_a_numpy_warning():
    import warnings

    tracker = Tracker()
    tracker.push_glove(0.0, np.full(44, 10.0))
    zeros = np.zeros((2, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        tracker.push_imu("hand", [0.01, 0.02], zeros, zeros, zeros)
        tracker.push_imu("hand", [np.inf, np.inf], zeros, zeros, zeros)  # inf - inf between them
    assert tracker.late_samples == 2 and any("finite time" in i for i in tracker.issues)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_imu_samples_are_judged_alike_one_at_a_time_or_in_packets(seed):
    """Frozen runs, NaN, saturated and late samples: the same verdicts and the same orientations
    whether the samples come one by one (the streamed path) or in packets (the batch path)."""
    rng = np.random.default_rng(seed)
    n = 1400  # 14 s at 100 Hz: past the AHRS's 10 s start-up window
    t = np.arange(n) / 100.0
    gyro = rng.normal(0.0, 0.3, (n, 3))
    accel = np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.2, (n, 3))
    mag = np.array([20.0, 0.0, -40.0]) + rng.normal(0.0, 0.5, (n, 3))
    for start in rng.choice(np.arange(1, n - 8), 12, replace=False):  # frozen runs of 2-6 repeats
        stop = start + int(rng.integers(2, 7))
        gyro[start:stop], accel[start:stop], mag[start:stop] = gyro[start - 1], accel[start - 1], mag[start - 1]
    gyro[rng.choice(n, 5)] = np.nan
    accel[rng.choice(n, 3)] = 400.0  # beyond full scale
    t[rng.choice(np.arange(1, n), 4)] -= 0.015  # late: before the sample ahead of them
    one, packets = Tracker(), Tracker()
    for i in range(n):
        one.push_imu("hand", t[i], gyro[i], accel[i], mag[i])
    ends = np.append(np.cumsum(rng.integers(1, 9, n)), n)
    ends = np.unique(np.minimum(ends, n))
    for start, stop in zip(np.concatenate([[0], ends[:-1]]), ends):
        packets.push_imu("hand", t[start:stop], gyro[start:stop], accel[start:stop], mag[start:stop])
    assert one.late_samples == packets.late_samples > 0
    assert sorted(one.issues) == sorted(packets.issues)
    assert any("values frozen" in i for i in one.issues) and any("implausible" in i for i in one.issues)
    a, b = one.filters["hand"], packets.filters["hand"]
    np.testing.assert_array_equal(a.timestamps, b.timestamps)
    np.testing.assert_array_equal(a.confidence, b.confidence)
    np.testing.assert_allclose(a.rotations, b.rotations, atol=1e-12)


def test_the_chain_reads_one_time_as_it_reads_many():
    """The tick's one-time read of an IMU's held orientation is the batch read's (gaps, start, end)."""
    from handfusion.fusion.imu_chain import HeldOrientations
    from handfusion.sensors.imu.streaming import OrientationFilter

    rng = np.random.default_rng(5)
    f = OrientationFilter("hand", init_s=1.0)
    t = np.concatenate([np.arange(300), np.arange(340, 500)]) / 100.0  # a 0.4 s gap: confidence 0 across it
    f.push(
        t,
        rng.normal(0.0, 0.5, (len(t), 3)),
        np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.1, (len(t), 3)),
        np.array([20.0, 0.0, -40.0]) + rng.normal(0.0, 0.5, (len(t), 3)),
    )
    held = HeldOrientations(f)
    queries = np.concatenate([[-1.0, t[0], t[-1], t[-1] + 1.0, 3.2], rng.uniform(0.0, 5.5, 200)])
    rot, conf = held.at(queries)
    assert (conf == 0).any() and (conf > 0).any()
    for q, r, c in zip(queries, rot, conf):
        r1, c1 = held.at_one(float(q))
        np.testing.assert_array_equal(r1, r)
        assert c1 == c


def test_imus_lost_mid_session_hand_over_to_the_camera(session):
    _, track = _track(session, imu_until_s=9.0)  # the IMUs' cable comes out at 9 s
    assert len(track) >= 14 * 60 - 2 and np.all(np.isfinite(track.joints))
    # A gap up to the AHRS's max_gap_s (0.25 s) is bridged by the last orientation; then the IMUs are gone.
    before, after = (track.timestamps > 6) & (track.timestamps < 9), track.timestamps > 9.3
    assert track.shares[before, 2].max() > 0.2 and np.all(track.shares[after, 2] == 0)
    step = np.linalg.norm(np.diff(track.dofs[:, :3], axis=0), axis=1)
    assert step[(track.timestamps[1:] > 8.9) & (track.timestamps[1:] < 9.5)].max() < 20.0  # no jump at the hand-over


def test_wrist_angles_come_from_the_forearm_imu_against_the_hand(session, batch):
    truth = session["truth/glove"]
    idx = np.clip(np.searchsorted(truth.timestamps, batch.timestamps), 0, len(truth) - 1)
    true_w, wrist = truth["dofs"][idx][:, cv.WRIST_DOFS], batch.dofs[:, cv.WRIST_DOFS]
    measured = batch.dof_confidence[:, cv.WRIST_DOFS[0]] > 0
    # Not before the IMU chain has started (FAST: 3 s); then every tick (the forearm IMU never drops out).
    assert np.all(measured == (batch.timestamps >= FAST.imu.init_s))
    assert np.all(wrist[~measured] == 0.0) and np.all(batch.dof_confidence[~measured][:, cv.WRIST_DOFS] == 0.0)
    for k in range(2):  # flexion, abduction: they follow the truth, off by the nominal mountings' error at most
        assert np.corrcoef(wrist[measured, k], true_w[measured, k])[0, 1] > 0.9
        assert np.median(np.abs(wrist[measured, k] - true_w[measured, k])) < 0.06


def test_wrist_angles_are_held_without_confidence_once_the_imus_are_lost(session):
    _, track = _track(session, imu_until_s=9.0)
    after = track.timestamps > 9.3  # beyond the AHRS's bridged gap
    wrist = track.dofs[:, cv.WRIST_DOFS]
    assert np.all(track.dof_confidence[after][:, cv.WRIST_DOFS] == 0.0)
    np.testing.assert_array_equal(wrist[after], np.broadcast_to(wrist[after][0], wrist[after].shape))
    lost = np.flatnonzero(after)[0]
    assert np.all(track.dof_confidence[lost - 30 : lost - 18][:, cv.WRIST_DOFS] > 0)  # measured until the cable came out


def test_wrist_angles_glide_back_when_the_imus_return(session):
    _, track = _track(session, imu_gap_s=(7.0, 8.0))  # the AHRS restarts after the gap and settles
    measured = track.dof_confidence[:, cv.WRIST_DOFS[0]] > 0
    back = np.flatnonzero(measured & (track.timestamps > 8.0))[0]
    assert not measured[back - 1] and track.timestamps[back] > 8.5
    wrist = track.dofs[:, cv.WRIST_DOFS]
    np.testing.assert_allclose(wrist[back], wrist[back - 1], atol=1e-12)  # from the held angles ...
    apart = np.abs(wrist[back + 30] - wrist[back - 1]).max()
    assert apart > 0.1  # (the new ones are far from them here)
    glide = np.abs(np.diff(wrist[back - 1 : back + 30], axis=0)).max(axis=1)
    assert glide.max() < 0.3 * apart  # ... in steps, not at once (handover_s is 6 ticks: 15 % in the first)


def test_the_cameras_pull_on_the_joints_is_smoothed(session, batch):
    # The stand-in depth joints carry 6 mm of noise per axis, new every frame.  Merged into the
    # rebuilt joints raw, that noise reaches the output; low-passed (joint_merge_cutoff_hz), the
    # output accelerates less and is no less accurate.
    raw = track_recording(
        session,
        depth_poses=stand_in_depth(session),
        options=dataclasses.replace(FAST, smoothing=SmoothingOptions(joint_merge_cutoff_hz=1e6)),
    )
    truth = session["truth/glove"]
    idx = np.clip(np.searchsorted(truth.timestamps, batch.timestamps), 0, len(truth) - 1)
    seen = batch.shares[:, 0] > 0.2
    seen[[0, -1]] = False  # no jitter at the ends

    def jitter(joints):  # mm per frame^2, mean over joints
        return joint_jitter(joints)[seen].mean()

    def error(joints):
        return np.linalg.norm(joints - truth["joints"][idx], axis=-1).mean(axis=1)[seen].mean()

    assert jitter(batch.joints) < 0.7 * jitter(raw.joints)
    assert error(batch.joints) <= error(raw.joints)
    assert jitter(truth["joints"][idx]) < jitter(batch.joints)  # the noise is still there, only smaller


@pytest.fixture(scope="module")
def visible_session(tmp_path_factory):
    from handfusion.sim.scenarios import Scenario

    path = tmp_path_factory.mktemp("fusion") / "visible.mcap"
    simulate_session(SessionConfig(scenario=Scenario.from_name("visible", 18.0), seed=6, user=3), path)
    return read_recording(path)


def _once(gate: threading.Event, fn, *args):
    assert gate.wait(60), "the tracker never asked for the fit's result"  # a guard against a hang only
    return fn(*args)


def _as_late_as_can_be(start):
    """``background.start`` on a thread whose fits finish only once the tracker asks for their result."""

    def start_held(fn, *args, process=True):
        gate = threading.Event()
        fit = start(_once, gate, fn, *args, process=False)
        result = fit.result

        def asked():
            gate.set()
            return result()

        fit.result = asked
        return fit

    return start_held


@pytest.mark.slow
def test_background_calibration_gives_the_same_poses_wherever_and_however_fast_it_runs(visible_session, monkeypatch):
    from handfusion.fusion import background

    often = dataclasses.replace(
        FAST, calibration=dataclasses.replace(FAST.calibration, glove_refit_frames=90)
    )  # glove refits every 3 s of labels
    batch = track_recording(visible_session, depth_poses=stand_in_depth(visible_session), options=often)  # in the worker process
    assert batch.calibration.glove_refits_adopted > 0 and batch.calibration.arm.calibrated
    real = background.start
    # On a thread instead, each fit done only when its result is asked for: the tick that asks must wait for it.
    monkeypatch.setattr(background, "start", _as_late_as_can_be(real))
    slow = track_recording(visible_session, depth_poses=stand_in_depth(visible_session), options=often)
    # Bit for bit where both run their BLAS on one thread (the worker always does); else apart by its rounding.
    np.testing.assert_allclose(slow.dofs, batch.dofs, rtol=0, atol=1e-6)
    monkeypatch.undo()
    # In the tick instead: the same fits, each in use six calibration ticks earlier.
    inline = track_recording(
        visible_session,
        depth_poses=stand_in_depth(visible_session),
        options=dataclasses.replace(often, calibration=dataclasses.replace(often.calibration, background=False)),
    )
    assert inline.calibration.glove_refits_adopted > 0
    assert np.nanmedian(np.abs(inline.dofs - batch.dofs)[:, cv.ARTICULATION]) < 0.01


@pytest.mark.slow
def test_fits_that_fail_in_the_background_leave_the_tracker_going(visible_session, monkeypatch):
    import math

    from handfusion.fusion import background

    real = background.start
    monkeypatch.setattr(background, "start", lambda fn, *args, process=True: real(math.sqrt, -1.0))  # every fit raises
    often = dataclasses.replace(FAST, calibration=dataclasses.replace(FAST.calibration, glove_refit_frames=90))
    track = track_recording(visible_session, depth_poses=stand_in_depth(visible_session), options=often)
    assert len(track.timestamps) > 0 and np.isfinite(track.joints).all()
    assert track.calibration.glove_refits_adopted == 0 and not track.calibration.arm.calibrated
    assert any("glove refit failed (ValueError: math domain error)" in i for i in track.issues), track.issues
    assert any("IMU arm calibration failed (ValueError" in i for i in track.issues)


@pytest.mark.slow
def test_a_depth_hand_far_from_the_calibrated_imu_chain_is_not_trusted(visible_session):
    """A depth hand turned 90 degrees from what the calibrated IMUs say is gated out of the global pose."""
    turn = matrix_from_rotvec([0.0, 0.0, np.pi / 2])

    def confused(t, pose):  # once the arm is calibrated (15 s), the network takes the hand for something turned
        if t <= 15.5 or not pose.hand_found:
            return pose
        centre = pose.joints[0]
        return DepthPose((pose.joints - centre) @ turn.T + centre, pose.confidence, True)

    _, reference = _track(visible_session)
    tracker, track = _track(visible_session, confused)
    assert tracker.arm.calibrated and tracker.depth_rejected > 0
    late = track.timestamps > 16.0
    angle = np.linalg.norm(
        rotvec_from_matrix(
            np.swapaxes(matrix_from_rotvec(track.dofs[late, 3:6]), -1, -2) @ matrix_from_rotvec(reference.dofs[late, 3:6])
        ),
        axis=-1,
    )
    assert np.degrees(np.median(angle)) < 20.0  # the fused hand follows the IMUs, not the turned depth


def _track_every_other_depth_frame(rec, options: TrackerOptions) -> tuple[FusedTrack, np.ndarray]:
    """The session with its depth at 15 Hz (every other frame), each frame used for up to 70 ms:
    the track and, per tick, the age (s) of the depth frame it had."""
    tracker = Tracker.for_recording(rec, options=dataclasses.replace(options, timing=TimingOptions(depth_max_age_s=0.07)))
    stamps = rec["truth/depth"].timestamps
    poses = []
    for _, kind, payload in _samples(rec, stand_in_depth(rec)):
        if kind == "glove":
            poses += tracker.push_glove(*payload)
        elif kind == "depth":
            if int(np.searchsorted(stamps, payload[0] - 1e-9)) % 2 == 0:
                poses += tracker.push_depth(payload[0], pose=payload[1])
        else:
            poses += tracker.push_imu(kind, *payload)
    track = FusedTrack.from_poses(poses + tracker.finish())
    used = stamps[::2]
    age = track.timestamps - used[np.clip(np.searchsorted(used, track.timestamps + 1e-9) - 1, 0, None)]
    return track, age


@pytest.mark.slow
def test_a_depth_frame_is_moved_to_the_tick_by_the_imus(visible_session):
    truth = visible_session["truth/glove"]
    growth = {}
    for propagate in (True, False):
        # The camera's pull on the joints unsmoothed, so that each tick shows its own frame's age.
        options = dataclasses.replace(FAST, propagate_depth=propagate, smoothing=SmoothingOptions(joint_merge_cutoff_hz=1e6))
        track, age = _track_every_other_depth_frame(visible_session, options)
        k = np.clip(np.searchsorted(truth.timestamps, track.timestamps - 1e-9), 0, len(truth) - 1)
        err = np.linalg.norm(track.joints - truth["joints"][k], axis=-1).mean(axis=1)
        calibrated = track.timestamps > 6.0  # the arm chain calibrated
        growth[propagate] = err[calibrated & (age > 0.03)].mean() - err[calibrated & (age < 0.005)].mean()
    # A frame 33-67 ms old is worse than a fresh one by the hand's motion since; moved by the IMU
    # chain's motion over that time, much less so.
    assert growth[False] > 0.5 and growth[True] < 0.7 * growth[False]


def test_a_hand_over_carries_the_last_pose_forward_by_a_modality_present_at_both_ticks():
    from handfusion.fusion.handover import ChainRef, carried_forward

    n = 3 + len(cv.ARTICULATION)
    last_vec, last_rot = np.arange(n, dtype=float), matrix_from_rotvec([0.1, -0.2, 0.3])
    turn, anchor = matrix_from_rotvec([0.0, 0.05, 0.0]), matrix_from_rotvec([0.2, 0.0, 0.0])
    r0 = matrix_from_rotvec([0.3, 0.1, 0.0])
    before = {"imu": ChainRef(1, r0, np.array([10.0, 0.0, 400.0]), anchor), "glove": np.zeros(n - 3)}
    now = {
        "imu": ChainRef(1, anchor.T @ turn @ anchor @ r0, np.array([12.0, -3.0, 401.0]), anchor),
        "glove": np.full(n - 3, 0.01),
    }
    vec, rot = carried_forward((last_vec, last_rot), before, now)
    np.testing.assert_allclose(vec[:3], last_vec[:3] + [2.0, -3.0, 1.0])  # the chain's wrist shift
    np.testing.assert_allclose(rot, turn @ last_rot, atol=1e-12)  # its turn, in the anchored frame
    np.testing.assert_allclose(vec[3:], last_vec[3:] + 0.01)  # the glove's change of each angle
    # A new arm calibration is no motion: the depth hand's change is used instead, else none.
    depth_turn = matrix_from_rotvec([0.0, 0.0, 0.1])
    before["depth"], now["depth"] = (np.eye(3), np.zeros(3)), (depth_turn, np.array([0.0, 5.0, 0.0]))
    now["imu"] = now["imu"]._replace(arm_id=2)
    vec, rot = carried_forward((last_vec, last_rot), before, now)
    np.testing.assert_allclose(vec[:3], last_vec[:3] + [0.0, 5.0, 0.0])
    np.testing.assert_allclose(rot, depth_turn @ last_rot, atol=1e-12)
    vec, rot = carried_forward((last_vec, last_rot), {}, now)
    np.testing.assert_array_equal(vec, last_vec)
    np.testing.assert_array_equal(rot, last_rot)


def test_results_are_read_only_and_the_calibration_state_typed(session, batch):
    tracker = Tracker.for_recording(session, options=FAST)
    g = session["glove"]
    poses = [p for k in range(30) for p in tracker.push_glove(g.timestamps[k], g["readings"][k])] + tracker.finish()
    for values in (poses[0].joints, poses[0].dofs, poses[0].methods["fused"][1], batch.joints, batch.methods["glove"][0]):
        with pytest.raises(ValueError, match="read-only"):
            values[0] = 1.0
    state = batch.calibration
    assert state.phalange_lengths_mm.shape == (5, 3) and state.base_joints_mm.shape == (5, 3)
    assert state.glove_coverage_fraction.shape == (len(cv.ARTICULATION),) and np.all(
        (state.glove_coverage_fraction >= 0) & (state.glove_coverage_fraction <= 1)
    )
    with pytest.raises(ValueError, match="read-only"):
        state.phalange_lengths_mm[0, 0] = 1.0
    again = json.loads(json.dumps(state.to_dict()))  # JSON-able, arm included
    np.testing.assert_array_equal(again["phalange_lengths_mm"], state.phalange_lengths_mm)
    assert again["arm"]["calibrated"] == state.arm.calibrated
    with pytest.raises(ValueError, match=r"phalange_lengths_mm must be \(5, 3\) mm"):
        type(state)(np.zeros(15))


def test_the_last_depth_pose_is_the_one_the_fusion_took(session):
    tracker = Tracker.for_recording(session, options=FAST)
    assert tracker.last_depth_pose is None
    depth = stand_in_depth(session)
    k = int(np.flatnonzero(depth.hand_found)[0])
    pose = DepthPose(depth.joints[k], depth.confidence[k], True)
    for i in range(3):  # the third bit-identical pose in a row is a frozen camera
        tracker.push_depth(0.1 * i, pose=pose)
        taken = tracker.last_depth_pose
        assert taken.hand_found == (i < 2)
    assert "frozen" in taken.reason
    tracker.push_depth(0.05, pose=pose)  # late: dropped, the last one taken stays
    assert tracker.last_depth_pose is taken


def _fitted_elsewhere(depth: DepthPoseSequence) -> DepthPoseSequence:
    """``depth`` as a model fit might leave it: each fingertip moved 4 mm along its middle phalanx
    (its distal flexion changed), the stand-in joints kept as the network's."""
    fitted = np.array(depth.joints)
    tips, dips, pips = cv.FINGER_CHAINS[:, 3], cv.FINGER_CHAINS[:, 2], cv.FINGER_CHAINS[:, 1]
    along = fitted[:, dips] - fitted[:, pips]
    fitted[:, tips] += 4.0 * along / np.linalg.norm(along, axis=-1, keepdims=True)
    return dataclasses.replace(depth, joints=fitted, network_joints=np.array(depth.joints))


def test_the_glove_labels_read_the_networks_joints_and_reruns_keep_them(session, monkeypatch):
    """The glove calibration's labels are the angles of the depth joints (the model fit's), less
    confident where the network's joints disagree: the depth poses carry those, in batch as in streaming."""
    from handfusion.fusion import self_calibration
    from handfusion.hand.angles import angles_from_joints

    depth = _fitted_elsewhere(stand_in_depth(session))
    glove_labels = self_calibration.glove_labels

    def labelled(poses) -> tuple[np.ndarray, np.ndarray, FusedTrack]:
        """The joints of the labelled frames, the labels' confidences, tracking ``poses``; and the track."""
        seen, confidences = [], []

        def spy(observations, model):
            labels, conf = glove_labels(observations, model)
            joints = np.array([o.pose.joints for o in observations])
            np.testing.assert_array_equal(labels, angles_from_joints(joints, "fixed", model)[:, cv.ARTICULATION])
            assert np.all(conf <= np.array([o.dof_confidence for o in observations])[:, cv.ARTICULATION])
            seen.append(joints)
            confidences.append(conf)
            return labels, conf

        monkeypatch.setattr(self_calibration, "glove_labels", spy)
        track = track_recording(session, depth_poses=poses, options=FAST)
        monkeypatch.undo()
        return np.concatenate(seen), np.concatenate(confidences), track

    def rows(joints) -> set:
        return {j.tobytes() for j in joints}

    joints, conf, batch = labelled(depth)
    assert len(joints) > 50
    assert rows(joints) <= rows(depth.joints[depth.hand_found])
    # Without the network's joints (no fit ran) the joints are the network's: nothing disagrees.
    again, unweighted, _ = labelled(dataclasses.replace(depth, network_joints=None))
    np.testing.assert_array_equal(again, joints)
    assert np.all(conf <= unweighted) and np.any(conf < 0.5 * unweighted)  # the moved fingertips' DIPs
    _, stream = _track(session, depth=depth)
    np.testing.assert_allclose(stream.dofs, batch.dofs, atol=1e-9)
    np.testing.assert_allclose(stream.joints, batch.joints, atol=1e-9)


class _SpyEstimator:
    """Stands in for the depth network: gives each frame's stand-in pose and records the crop prior
    it was given, by the frame's number (frames told apart by their bytes)."""

    def __init__(self, rec, poses: DepthPoseSequence, lost_from_s: float):
        frames = rec["depth"]["depth"]
        self.number = {np.asarray(frames[k]).tobytes(): k for k in range(len(rec["depth"].timestamps))}
        self.poses, self.priors = poses, {}
        self.lost = np.asarray(rec["depth"].timestamps) >= lost_from_s  # the network loses the hand from here on

    def estimate(self, depth, intrinsics, depth_unit_mm=None, previous=None, *, side="right", refine=True, prior=None):
        if not np.asarray(depth).any():
            return DepthPose.not_found("no depth")  # out of view: these frames are alike
        k = self.number[np.asarray(depth).tobytes()]
        assert k not in self.priors  # each frame estimated once
        self.priors[k] = prior
        if self.lost[k]:
            return DepthPose.not_found("no confident hand")
        p = self.poses
        return DepthPose(p.joints[k], p.confidence[k], bool(p.hand_found[k]))


def test_a_depth_frame_is_cropped_where_the_imu_chain_puts_the_hand(session):
    """Once the arm chain is anchored, each frame the network is run on gets the chain's predicted
    wrist as a crop prior: near the true wrist at that frame, also after the network lost the hand."""
    from handfusion.sensors.depth.crop import CropPrior

    stamps = session["depth"].timestamps
    spy = _SpyEstimator(session, stand_in_depth(session), 9.0)
    track = track_recording(session, options=FAST, depth_estimator=spy)
    assert track.depth_poses is not None and len(track.depth_poses.hand_found) == len(stamps)
    with_depth = [k for k in range(len(stamps)) if np.asarray(session["depth"]["depth"][k]).any()]
    assert max(spy.priors) == with_depth[-1]  # the frames after the last tick too (finish)
    given = sorted(k for k, p in spy.priors.items() if p is not None)
    assert given and all(isinstance(spy.priors[k], CropPrior) for k in given)
    wrist = np.asarray(session["truth/depth"]["joints"], float)[:, 0]
    late = [k for k in given if stamps[k] >= 9.0]  # the hand lost to the network: the chain carries it
    assert late
    error = np.array([np.linalg.norm(spy.priors[k].wrist_mm - wrist[k]) for k in late])
    assert np.median(error) < 40.0
    assert np.all(error < np.array([spy.priors[k].radius_mm for k in late]) + 40.0)


def test_a_frame_waiting_for_its_tick_is_estimated_from_the_pose_before_it():
    """A pose pushed behind a frame still waiting for its tick (a frozen frame's "no hand") does not
    become that frame's previous pose: the estimate starts from what came before, as in batch."""
    from handfusion.camera import SR305
    from handfusion.fusion.depth_observations import DepthStage
    from handfusion.fusion.issues import IssueLog

    class Recorder:
        def __init__(self):
            self.previous = []

        def estimate(self, depth, intrinsics, depth_unit_mm=None, previous=None, *, side="right", refine=True, prior=None):
            self.previous.append(previous)
            return DepthPose.not_found("stand-in")

    class NoChain:
        def pose(self, t):
            return None

    o = TrackerOptions()
    rec = Recorder()
    stage = DepthStage(o.noise, o.gates, o.admission, True, 1, "right", IssueLog(), rec, SR305.intrinsics, 0.125)
    before = DepthPose.not_found("the frame before")
    stage.put(0.0, before)
    stage.put_frame(0.1, np.ones((480, 640)))
    frozen = DepthPose.not_found("frozen: the same frame again")
    stage.put(0.2, frozen)
    assert stage.last_pose is before  # the frame at 0.1 is still to come
    stage.estimate_pending(NoChain())  # both taken in order: the frame, then the frozen one's pose
    assert rec.previous == [before]
    assert stage.last_pose is frozen
