"""The AHRS methods behind one interface: batch and sample by sample alike, bit for bit; VQF as its
own library gives it; frames and units; restarts keep what they should."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from handfusion.sensors.imu.frames import enu_from_nwu, nwu_from_enu
from handfusion.sensors.imu.methods import METHODS, heading_disagrees, make_ahrs

RATE = 100.0


def samples(seed=0, n=1500):
    """A turning IMU with noise: gyro rad/s, accel m/s^2, mag uT (some rows NaN), sample periods (s)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    gyro = np.stack([0.8 * np.sin(2 * np.pi * f * t) for f in (0.2, 0.13, 0.31)], axis=1) + rng.normal(0, 0.01, (n, 3))
    accel = np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.3, (n, 3))
    mag = np.array([20.0, 0.0, -40.0]) + rng.normal(0, 0.5, (n, 3))
    mag[rng.choice(n, 40, replace=False)] = np.nan
    dt = np.full(n, 1.0 / RATE)
    dt[rng.choice(n, 30, replace=False)] = 0.013  # jittered periods
    restart = np.zeros(n, bool)
    restart[[600, 1100]] = True
    return gyro, accel, mag, dt, restart


@pytest.mark.parametrize("method", METHODS)
def test_a_batch_is_the_same_as_sample_by_sample_bit_for_bit(method):
    gyro, accel, mag, dt, restart = samples()
    batch = make_ahrs(method, RATE).update_batch(gyro, accel, mag, dt, restart)
    one = make_ahrs(method, RATE)
    quats, conf, disturbed, doubtful = [], [], [], []
    for i in range(len(gyro)):
        if restart[i]:
            one.restart()
        m = mag[i] if np.isfinite(mag[i]).all() else None
        q, _, d, h = one.step(gyro[i], accel[i], m, dt[i])
        quats.append(q), disturbed.append(d), doubtful.append(h), conf.append(one.confidence)
        assert np.array_equal(one.quaternion, q)
    assert np.array_equal(np.array(quats), batch.quaternions)
    assert np.array_equal(np.array(conf), batch.confidence)
    assert np.array_equal(np.array(disturbed), batch.magnetometer_disturbed)
    assert np.array_equal(np.array(doubtful), batch.heading_doubtful)
    # Missing magnetometer rows are doubtful, the start-ups (after each restart too) have confidence 0.
    assert np.all(batch.heading_doubtful[~np.isfinite(mag).all(axis=1)])
    assert np.all(batch.confidence[600:890] == 0.0) and np.all(batch.confidence[:290] == 0.0)  # 3 s


def test_vqf_is_the_library_s_own_filter_turned_into_nwu():
    from vqf import VQF

    gyro, accel, mag, *_ = samples(1)
    mag = np.nan_to_num(mag, nan=0.0) + np.where(np.isfinite(mag), 0.0, [20.0, 0.0, -40.0])
    own = VQF(1.0 / RATE).updateBatch(np.ascontiguousarray(gyro), np.ascontiguousarray(accel), np.ascontiguousarray(mag))
    ours = make_ahrs("vqf", RATE, reference_from_start=False).update_batch(gyro, accel, mag)
    assert np.array_equal(ours.quaternions, nwu_from_enu(own["quat9D"]))
    assert np.array_equal(ours.magnetometer_disturbed, own["magDistDetected"])


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31))
def test_enu_and_nwu_are_one_quarter_turn_about_up_apart(seed):
    r = Rotation.random(random_state=seed)
    q = r.as_quat(scalar_first=True)
    nwu = Rotation.from_quat(nwu_from_enu(q), scalar_first=True)
    # North is ENU's y and NWU's x; up is z in both: the same sensor axis points there.
    assert np.allclose(nwu.inv().apply([1.0, 0.0, 0.0]), r.inv().apply([0.0, 1.0, 0.0]), atol=1e-12)
    assert np.allclose(nwu.inv().apply([0.0, 0.0, 1.0]), r.inv().apply([0.0, 0.0, 1.0]), atol=1e-12)
    assert np.allclose(enu_from_nwu(nwu_from_enu(q)), q, atol=1e-12)


def test_both_methods_agree_with_a_still_level_imu_facing_north():
    n = 600
    gyro, accel = np.zeros((n, 3)), np.tile([0.0, 0.0, 9.81], (n, 1))
    mag = np.tile([20.0, 0.0, -40.0], (n, 1))  # x north, field pointing down: NWU's identity
    for method in METHODS:
        q = make_ahrs(method, RATE).update_batch(gyro, accel, mag).quaternions[-1]
        assert Rotation.from_quat(q, scalar_first=True).magnitude() < math.radians(0.5), method


def test_a_field_off_north_makes_the_heading_disagree():
    q = np.tile([1.0, 0.0, 0.0, 0.0], (3, 1))
    turn = np.radians([5.0, 15.0, 180.0])
    mag = np.stack([20 * np.cos(turn), 20 * np.sin(turn), np.full(3, -40.0)], axis=1)
    assert heading_disagrees(q, mag).tolist() == [False, True, True]
    assert not heading_disagrees(q[:1], np.full((1, 3), np.nan))[0]


def test_a_vqf_restart_keeps_the_gyro_bias_and_the_magnetic_reference():
    gyro, accel, mag, *_ = samples(2)
    ahrs = make_ahrs("vqf", RATE)
    ahrs.update_batch(gyro, accel, np.nan_to_num(mag, nan=0.0) + np.where(np.isfinite(mag), 0.0, [20.0, 0.0, -40.0]))
    bias, norm, dip = ahrs.gyro_bias, ahrs._vqf.getMagRefNorm(), ahrs._vqf.getMagRefDip()
    ahrs.restart()
    assert np.array_equal(ahrs.gyro_bias, bias) and norm > 0
    assert (ahrs._vqf.getMagRefNorm(), ahrs._vqf.getMagRefDip()) == (norm, dip)
    assert ahrs.starting


def test_an_unknown_method_is_refused_by_name():
    with pytest.raises(ValueError, match="unknown AHRS method 'madgwick'"):
        make_ahrs("madgwick", RATE)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("chunk", [1, 7, 333])
def test_batches_of_any_size_continue_one_another(method, chunk):
    """The state a batch leaves (the filter's, and the history its flags look back on) is what the
    next one needs: chunked batches give the one batch's result."""
    gyro, accel, mag, dt, restart = samples(3)
    whole = make_ahrs(method, RATE).update_batch(gyro, accel, mag, dt, restart)
    ahrs, parts = make_ahrs(method, RATE), []
    for s in range(0, len(gyro), chunk):
        parts.append(ahrs.update_batch(*(a[s : s + chunk] for a in (gyro, accel, mag, dt, restart))))
    for field in ("quaternions", "confidence", "magnetometer_disturbed", "heading_doubtful"):
        assert np.array_equal(np.concatenate([getattr(p, field) for p in parts]), getattr(whole, field)), field
