import numpy as np

from handfusion import conventions as cv
from handfusion.hand.kinematics import forward_kinematics
from handfusion.sim.motion import minimum_jerk, random_motion


def test_motion_stays_within_limits_and_in_front_of_the_camera():
    dofs = random_motion(3000, np.random.default_rng(0))
    art = dofs[:, cv.ARTICULATION]
    assert np.all(art >= cv.DOF_LOWER[cv.ARTICULATION]) and np.all(art <= cv.DOF_UPPER[cv.ARTICULATION])
    joints = forward_kinematics(dofs).joints
    assert np.all(joints[..., 2] > 200.0) and np.all(joints[..., 2] < 800.0)


def test_motion_is_smooth_and_seeded():
    a = random_motion(900, np.random.default_rng(1))
    b = random_motion(900, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    speed = np.abs(np.diff(a[:, cv.ARTICULATION], axis=0)) * 30.0  # rad/s
    assert speed.max() < 8.0  # fast but human finger motion
    assert np.ptp(a[:, cv.DOF_INDEX["index_pip_flexion"]]) > 0.5  # it does move


def test_dip_follows_pip():
    dofs = random_motion(3000, np.random.default_rng(2))
    pip, dip = dofs[:, cv.DOF_INDEX["middle_pip_flexion"]], dofs[:, cv.DOF_INDEX["middle_dip_flexion"]]
    slope = np.polyfit(pip, dip, 1)[0]
    assert 0.5 < slope < 0.8


def test_minimum_jerk_profile():
    s = np.linspace(0, 1, 101)
    m = minimum_jerk(s)
    assert m[0] == 0 and m[-1] == 1 and np.all(np.diff(m) >= 0)
    np.testing.assert_allclose(np.gradient(m, s)[[0, -1]], 0.0, atol=0.01)
