import numpy as np
from hypothesis import given, settings

from handfusion import conventions as cv
from handfusion.hand.kinematics import forward_kinematics
from handfusion.hand.mapping import hd_from_hg, hg_from_hd, palm_centre
from handfusion.hand.model import default_hand

from conftest import dofs_within_limits, rotvecs, sides, translations, unit_poses


def test_retained_and_discarded_centres():
    hand = default_hand()
    joints = forward_kinematics(np.zeros(cv.N_DOF), hand).joints
    centres, retained = hg_from_hd(joints, hand)
    assert retained.sum() == 21
    assert {cv.HG_CENTRES[i] for i in np.flatnonzero(~retained)} == set(cv.HG_DISCARDED)
    assert np.isnan(centres[~retained]).all() and not np.isnan(centres[retained]).any()
    assert "palm_back" not in cv.HG_DISCARDED and "palm_middle" in cv.HG_DISCARDED
    np.testing.assert_array_equal(hd_from_hg(centres, hand), joints)


@settings(max_examples=50, deadline=None)
@given(unit_poses, translations, rotvecs, sides)
def test_hd_joints_are_the_retained_centres_of_any_pose(unit, translation, rotvec, side):
    hand = default_hand(side)
    kin = forward_kinematics(dofs_within_limits(unit, translation, rotvec), hand)
    np.testing.assert_array_equal(hd_from_hg(kin.centres, hand), kin.joints)


def test_eq4_palm_centre_at_rest_by_hand():
    hand = default_hand()
    c = dict(zip(cv.HG_CENTRES, hand.rest_centres))
    xy = np.mean([c["palm_pinky"][:2], c["palm_index"][:2], c["palm_left"][:2], c["palm_right"][:2]], axis=0)
    z = 0.5 * (c["pinky_base"][2] + c["index_base"][2])
    got = palm_centre(hand.rest_centres, np.eye(3), np.zeros(3), hand)
    np.testing.assert_allclose(got, [*xy, z])
    # It is the middle of the palm: between the wrist and the knuckles.
    assert 0.2 * c["middle_base"][1] < got[1] < 0.8 * c["middle_base"][1]


@settings(max_examples=30, deadline=None)
@given(unit_poses, translations, rotvecs)
def test_eq4_moves_with_the_hand(unit, translation, rotvec):
    hand = default_hand()
    dofs = dofs_within_limits(unit, translation, rotvec)
    kin = forward_kinematics(dofs, hand)
    rot, origin = kin.rotations[:, cv.HAND], kin.translations[:, cv.HAND]
    rest = palm_centre(hand.rest_centres, np.eye(3), np.zeros(3), hand)
    # Palm centres and knuckles are rigid in the hand frame, so the estimate is too.
    np.testing.assert_allclose(palm_centre(kin.centres, rot, origin, hand), (rot @ rest) + origin, atol=1e-9)
