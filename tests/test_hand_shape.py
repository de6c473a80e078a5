import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handfusion import conventions as cv
from handfusion.calibration.hand_shape import HandShapeEstimator, _nanmedian
from handfusion.hand.angles import angles_from_joints
from handfusion.hand.kinematics import forward_kinematics
from handfusion.hand.model import default_hand
from handfusion.sim.motion import random_motion
from handfusion.sim.regression_noise import off_plane_noise
from handfusion.sim.users import User


def _regressed_joints(user: User, seconds: float, seed: int):
    """What a depth network would see of ``user`` for ``seconds`` at 30 Hz: off-plane + isotropic noise."""
    rng = np.random.default_rng(seed)
    model = user.hand_model()
    kin = forward_kinematics(random_motion(int(30 * seconds), rng), model)
    normals = kin.rotations[:, cv.FINGER_PHALANGES[:, 0]][..., 0]
    return model, off_plane_noise(kin.joints, normals, rng), rng


@pytest.mark.parametrize("index", [3, 8, 21])
def test_bone_lengths_within_2_mm_after_30_s(index):
    user = User.from_index(index)
    truth, joints, rng = _regressed_joints(user, 30.0, index)
    confidence = rng.uniform(0.75, 1.0, joints.shape[:2])
    template = default_hand(user.side)
    estimate = HandShapeEstimator(template).update(joints, confidence)
    error = np.abs(estimate.phalange_lengths - truth.phalange_lengths)
    assert error.max() < 2.0, error
    # The template (a median hand) was further off than that.
    assert np.abs(template.phalange_lengths - truth.phalange_lengths).max() > 2.0
    np.testing.assert_allclose(estimate.base_joints, truth.rest_joints[cv.FINGER_CHAINS[:, 0]], atol=2.5)


def test_outlier_frames_and_unconfident_joints_are_ignored():
    user = User.from_index(4)
    truth, joints, rng = _regressed_joints(user, 30.0, 1)
    joints = joints.copy()
    bad = rng.uniform(size=len(joints)) < 0.15  # 15 % of frames are garbage but claim confidence
    joints[bad] = rng.normal(0.0, 200.0, joints[bad].shape) + [0, 0, 450]
    confidence = np.ones(joints.shape[:2])
    confidence[:, cv.HD_INDEX["index_tip"]] = 0.1  # never confidently seen
    joints[:, cv.HD_INDEX["index_tip"]] = np.nan
    template = default_hand()
    estimate = HandShapeEstimator(template).update(joints, confidence)
    error = np.abs(estimate.phalange_lengths - truth.phalange_lengths)
    assert estimate.measurements[1, 2] == 0 and estimate.phalange_lengths[1, 2] == template.phalange_lengths[1, 2]
    error[1, 2] = 0.0
    assert error.max() < 2.5, error


def test_personalised_model_drives_kinematics_and_angles():
    user = User.from_index(6)
    truth, joints, rng = _regressed_joints(user, 30.0, 2)
    estimator = HandShapeEstimator(default_hand())
    model = estimator.update(joints, np.ones(joints.shape[:2])).to_model(default_hand())
    np.testing.assert_allclose(model.phalange_lengths, truth.phalange_lengths, atol=2.0)
    # The personalised model is a full H_G model: FK and the fixed-plane inversion stay exact.
    dofs = random_motion(50, rng)
    measured = angles_from_joints(forward_kinematics(dofs, model).joints, "fixed", model)
    np.testing.assert_allclose(measured[:, cv.ARTICULATION], dofs[:, cv.ARTICULATION], atol=1e-9)

    # And its joints match the user's better than the template's do.
    def err(m):
        return np.linalg.norm(forward_kinematics(dofs, m).joints - forward_kinematics(dofs, truth).joints, axis=-1).mean()

    assert err(model) < 0.5 * err(default_hand())


def test_estimator_memory_is_bounded():
    user = User.from_index(2)
    _, joints, _ = _regressed_joints(user, 10.0, 3)
    estimator = HandShapeEstimator(default_hand(), max_frames=100)
    for chunk in np.array_split(joints, 6):
        estimate = estimator.update(chunk, np.ones(chunk.shape[:2]))
    assert estimate.measurements.max() == 100
    with pytest.raises(ValueError, match="frames"):
        estimator.update(joints[:5], np.ones((4, 21)))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 1300), st.floats(0.0, 1.0), st.integers(0, 2**31))
def test_the_shapes_median_is_numpys_nanmedian(n, nan_share, seed):
    rng = np.random.default_rng(seed)
    x = np.round(rng.normal(30.0, 5.0, (n, 5, 3)), 1)  # rounded: ties
    x[rng.random(x.shape) < nan_share] = np.nan
    with warnings.catch_warnings():  # all-NaN columns
        warnings.simplefilter("ignore", RuntimeWarning)
        expected = np.nanmedian(x, axis=0) if n else np.full((5, 3), np.nan)
    np.testing.assert_array_equal(_nanmedian(x), expected)
