import numpy as np
import pytest

from handfusion import conventions as cv
from handfusion.eval.angle_table import FLEXION_LABELS, SUPPLEMENT_JOINTS, angle_error_table, reproduce_table1
from handfusion.hand.angles import angles_from_joints
from handfusion.hand.kinematics import forward_kinematics
from handfusion.hand.model import default_hand
from handfusion.sim.motion import random_motion
from handfusion.sim.regression_noise import off_plane_noise


@pytest.fixture(scope="module")
def tables():
    return reproduce_table1(n_sequences=4, n_frames=600, seed=11)


def test_fixed_plane_beats_dynamic_plane_on_every_finger_flexion_joint(tables):
    off_plane, _ = tables
    finger_joints = [i for i, label in enumerate(FLEXION_LABELS) if not label.startswith("Thumb")]
    assert len(finger_joints) == 12
    for stat in (0, 1):  # mean, median
        fixed = off_plane.stats["fixed"][finger_joints, stat]
        dynamic = off_plane.stats["dynamic"][finger_joints, stat]
        assert np.all(fixed < dynamic), (stat, fixed, dynamic)
    assert off_plane.wins(0) and off_plane.wins(1)


def test_tables_are_printed_in_the_supplement_layout(tables):
    text = tables[0].format(SUPPLEMENT_JOINTS)
    lines = text.splitlines()
    assert [line.split()[0] + " " + line.split()[1] for line in lines[3:]] == list(SUPPLEMENT_JOINTS)
    assert all(len(line.split()) == 2 + 1 + 6 for line in lines[3:])  # label, DOF, 2 x (mu, med, var)


def test_errors_vanish_without_noise_for_the_fixed_plane_method():
    rng = np.random.default_rng(2)
    dofs = random_motion(200, rng)
    joints = forward_kinematics(dofs, default_hand()).joints
    table = angle_error_table(dofs, joints, "clean")
    assert table.stats["fixed"].max() < 1e-9
    # Dynamic plane measures the base joint's bend in the plane of abduction and flexion.
    assert table.stats["dynamic"][[FLEXION_LABELS.index("Index Bottom")], 0] > 1e-3


def test_off_plane_noise_moves_joints_along_the_digit_normals_only():
    rng = np.random.default_rng(4)
    kin = forward_kinematics(random_motion(50, rng))
    normals = kin.rotations[:, cv.FINGER_PHALANGES[:, 0]][..., 0]
    noisy = off_plane_noise(kin.joints, normals, rng, isotropic_mm=0.0)
    delta = noisy - kin.joints
    assert np.all(delta[:, cv.PALM_JOINTS] == 0)
    moved = delta[:, cv.FINGER_CHAINS[:, 1:]]
    along = np.sum(moved * normals[:, :, None, :], axis=-1, keepdims=True)
    np.testing.assert_allclose(moved, along * normals[:, :, None, :], atol=1e-9)
    spread = np.std(along[..., 0], axis=(0, 2))
    assert np.all((spread > 2.5) & (spread < 10.0))


@pytest.mark.slow
def test_figure1_shows_straight_fingers_bent_by_the_dynamic_plane_only(tmp_path):
    from handfusion.eval.angle_table import Table1Run
    from handfusion.eval.figure1 import figure1_poses, flexion_errors_deg, rebuilt_hands, write_figure1

    run = Table1Run.simulate(3, 300, seed=1)
    finger_flexion = cv.FLEXION[1:].reshape(-1)
    frames = figure1_poses(run, straight=2, bent=2)
    assert len(frames) == 4 and min(abs(a - b) for i, a in enumerate(frames) for b in frames[i + 1 :]) >= 90
    most = np.abs(run.dofs[:, finger_flexion]).max(axis=1)
    assert most[frames[:2]].max() <= np.percentile(most, 5) < most[frames[2:]].min()
    # Each row is the default hand in its own frame, with the angles its method measured.
    hands = rebuilt_hands(run, frames)
    np.testing.assert_allclose(hands["truth"][:, cv.WRIST], 0.0, atol=1e-9)
    dofs = np.zeros((4, cv.N_DOF))
    dofs[:, cv.ARTICULATION] = angles_from_joints(run.off_plane[frames], "dynamic")[:, cv.ARTICULATION]
    np.testing.assert_allclose(hands["dynamic"], forward_kinematics(dofs).joints, atol=1e-9)
    # What the figure shows, over more straight poses than it draws: the dynamic plane bends
    # straight fingers (its flexion is never negative, so noise only adds), the fixed plane less.
    straight = figure1_poses(run, straight=8, bent=0, apart=30)
    errors = flexion_errors_deg(run, straight)
    assert errors["dynamic"].mean() > 1.3 * errors["fixed"].mean(), errors
    measured = angles_from_joints(run.off_plane[straight], "dynamic")[:, finger_flexion]
    assert (measured.sum(axis=1) > run.dofs[straight][:, finger_flexion].sum(axis=1)).all()
    path = write_figure1(run, tmp_path / "fig1.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 20_000
