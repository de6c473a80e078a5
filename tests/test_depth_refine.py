"""The depth pose refiner: it turns with the hand, learns a systematic voting error, survives a
weights file, leaves unframeable joints alone, and on the shipped network lowers the error."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

torch = pytest.importorskip("torch")

from handfusion import conventions as cv  # noqa: E402
from handfusion.hand.kinematics import forward_kinematics  # noqa: E402
from handfusion.hand.rotations import matrix_from_rotvec  # noqa: E402
from handfusion.sensors.depth.refine import N_JOINT_FEATURES, PoseRefiner  # noqa: E402
from handfusion.sensors.depth.refine_fit import fit_pose_refiner, refiner_examples  # noqa: E402
from handfusion.sim.motion import random_key_poses  # noqa: E402
from handfusion.sim.users import User  # noqa: E402

D_IN = 3 * cv.N_HD_JOINTS + N_JOINT_FEATURES * cv.N_HD_JOINTS + 3


def _hands(n: int, seed: int) -> np.ndarray:
    """``(n, 21, 3)`` mm: eight simulated users' hands in random poses and orientations, 300–600 mm away."""
    rng = np.random.default_rng(seed)
    dofs = np.zeros((n, cv.N_DOF))
    dofs[:, cv.ARTICULATION] = random_key_poses(n, rng)
    dofs[:, cv.GLOBAL_ROTATION] = rng.normal(0.0, 1.2, (n, 3))
    user = rng.integers(1000, 1008, n)
    out = np.empty((n, cv.N_HD_JOINTS, 3))
    for u in np.unique(user):
        out[user == u] = forward_kinematics(dofs[user == u], User.from_index(int(u)).hand_model()).joints
    place = np.stack([rng.uniform(-80, 80, n), rng.uniform(-60, 60, n), rng.uniform(300, 600, n)], axis=-1)
    return out - out.mean(axis=1, keepdims=True) + place[:, None]


def _random_refiner(seed: int = 0) -> PoseRefiner:
    rng = np.random.default_rng(seed)
    sizes = (D_IN, 32, 32, 3 * cv.N_HD_JOINTS)
    weights = tuple((rng.normal(0, 0.3, (a, b)) / np.sqrt(a)).astype(np.float32) for a, b in zip(sizes[:-1], sizes[1:]))
    biases = tuple(rng.normal(0, 0.1, b).astype(np.float32) for b in sizes[1:])
    return PoseRefiner(rng.normal(0, 0.1, D_IN), rng.uniform(0.5, 2.0, D_IN), weights, biases)


def _tips_short(truth: np.ndarray, mm: float) -> np.ndarray:
    """The truth with every fingertip moved ``mm`` towards its last joint (as the votes pull them)."""
    voted = truth.copy()
    tips, dips = cv.FINGER_CHAINS[:, 3], cv.FINGER_CHAINS[:, 2]
    bone = truth[:, tips] - truth[:, dips]
    voted[:, tips] -= mm * bone / np.linalg.norm(bone, axis=-1, keepdims=True)
    return voted


@settings(max_examples=25)
@given(st.tuples(*[st.floats(-np.pi, np.pi)] * 3), st.integers(0, 50))
def test_the_correction_turns_with_the_camera(rotvec, seed):
    """Turning the hand about the camera's centre turns the refined joints with it: the refiner
    works in the palm frame, and the view direction turns along."""
    refiner = _random_refiner()
    joints = _hands(1, seed)[0]
    features = np.random.default_rng(seed).uniform(0, 1, (cv.N_HD_JOINTS, N_JOINT_FEATURES))
    r = matrix_from_rotvec(np.array(rotvec))
    turned = refiner.apply(joints @ r.T, features)
    np.testing.assert_allclose(turned, refiner.apply(joints, features) @ r.T, atol=2e-3)


def test_the_refiner_is_batch_first():
    refiner = _random_refiner()
    joints = _hands(6, 1).reshape(2, 3, cv.N_HD_JOINTS, 3)
    features = np.random.default_rng(2).uniform(0, 1, (2, 3, cv.N_HD_JOINTS, N_JOINT_FEATURES))
    batch = refiner.apply(joints, features)
    assert batch.shape == joints.shape
    np.testing.assert_allclose(batch[1, 2], refiner.apply(joints[1, 2], features[1, 2]), atol=1e-9)


@pytest.mark.slow  # fits the refiner on simulated frames (training)
def test_fitting_learns_the_fingertips_systematic_shortfall():
    """Votes that put every tip 6 mm short along its bone, plus 1 mm of noise on every joint: the
    fitted refiner puts the tips back (to within what the noisy bones let it know of their direction)
    and leaves the other joints at their noise (a mean of 1.6 mm)."""
    truth = _hands(2400, 3)
    rng = np.random.default_rng(4)
    voted = _tips_short(truth, 6.0) + rng.normal(0.0, 1.0, truth.shape)
    features = np.zeros(truth.shape[:2] + (N_JOINT_FEATURES,))
    refiner = fit_pose_refiner(voted, features, truth, hidden=128, epochs=40, dropout=0.0)
    assert "held-out" in refiner.report

    new_truth = _hands(200, 5)
    new_voted = _tips_short(new_truth, 6.0) + rng.normal(0.0, 1.0, new_truth.shape)
    before = np.linalg.norm(new_voted - new_truth, axis=-1)
    after = np.linalg.norm(refiner.apply(new_voted, features[:200]) - new_truth, axis=-1)
    tips = cv.FINGER_CHAINS[:, 3]
    assert before[:, tips].mean() > 5.5
    assert after[:, tips].mean() < 3.0
    assert after.mean() < 1.8


def test_fitting_is_seeded():
    truth = _hands(120, 6)
    voted = _tips_short(truth, 4.0)
    features = np.zeros(truth.shape[:2] + (N_JOINT_FEATURES,))
    a, b = (fit_pose_refiner(voted, features, truth, hidden=16, epochs=2) for _ in range(2))
    assert all(np.array_equal(x, y) for x, y in zip(a.weights, b.weights))


def test_too_few_frames_to_fit_is_a_clear_error():
    truth = _hands(5, 7)
    with pytest.raises(ValueError, match="5 usable frames"):
        fit_pose_refiner(truth, np.zeros(truth.shape[:2] + (N_JOINT_FEATURES,)), truth)


def test_the_refiner_survives_a_weights_file(tmp_path):
    refiner = _random_refiner(3)
    torch.save({"refiner": refiner.to_dict()}, tmp_path / "w.pt")
    loaded = PoseRefiner.from_dict(torch.load(tmp_path / "w.pt", weights_only=True)["refiner"])
    joints = _hands(4, 8)
    features = np.ones(joints.shape[:2] + (N_JOINT_FEATURES,))
    np.testing.assert_array_equal(loaded.apply(joints, features), refiner.apply(joints, features))
    bad = refiner.to_dict()
    bad["weights"] = bad["weights"][:-1]
    with pytest.raises(ValueError, match="refiner"):
        PoseRefiner.from_dict(bad)


def test_joints_without_a_palm_frame_are_left_as_they_are():
    refiner = _random_refiner()
    joints = np.zeros((2, cv.N_HD_JOINTS, 3))
    joints[1] = _hands(1, 9)[0]
    with np.errstate(all="raise"):
        out = refiner.apply(joints, np.zeros(joints.shape[:2] + (N_JOINT_FEATURES,)))
    np.testing.assert_array_equal(out[0], joints[0])
    assert not np.array_equal(out[1], joints[1])


@pytest.fixture(scope="module")
def shipped():
    from handfusion.sensors.depth.estimator import DepthPoseEstimator

    torch.set_num_threads(1)
    return DepthPoseEstimator.default()


@pytest.mark.slow
def test_the_shipped_refiner_lowers_the_error_on_held_out_users(shipped):
    """On test frames of users never trained on, refined joints are closer to the truth than the
    votes (evaluate-depth over 500 frames: see docs; here 40 frames)."""
    from handfusion.sensors.depth.estimator import DepthPoseEstimator
    from handfusion.sensors.depth.synth import SceneConfig, frame_rng, synth_frame

    assert shipped.refiner is not None, "the shipped depth model has no pose refiner"
    votes_only = DepthPoseEstimator.load(shipped.source)
    votes_only.refiner = None
    refined, voted = [], []
    for i in range(40):
        fr = synth_frame(frame_rng(777, i), SceneConfig.test())
        a, b = shipped.estimate(fr.depth, fr.intrinsics), votes_only.estimate(fr.depth, fr.intrinsics)
        if a.hand_found and b.hand_found:
            refined.append(np.linalg.norm(a.joints - fr.joints, axis=-1).mean())
            voted.append(np.linalg.norm(b.joints - fr.joints, axis=-1).mean())
    assert len(refined) >= 35
    assert np.mean(refined) < 0.85 * np.mean(voted)
    assert "refine" in a.timings


@pytest.mark.slow
def test_refiner_examples_are_the_same_for_any_number_of_workers(shipped):
    one = refiner_examples(shipped.source, 6, seed=11, workers=1)
    two = refiner_examples(shipped.source, 6, seed=11, workers=2)
    assert len(one[0]) >= 4
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a, b)
