import json

import numpy as np
import pytest

from handfusion import conventions as cv
from handfusion.hand.kinematics import forward_kinematics
from handfusion.sim.arm import hand_dofs
from handfusion.sim.scenarios import PERIOD_KINDS, Scenario, ScenarioError
from handfusion.sim.users import User


def test_named_scenarios_cover_the_duration():
    mixed = Scenario.from_name("mixed", 60.0)
    assert mixed.periods[0].kind == "visible" and mixed.periods[-1].kind == "visible"
    assert {p.kind for p in mixed.periods} == set(PERIOD_KINDS)
    assert mixed.duration_s == pytest.approx(60.0)
    t = np.linspace(0, 59.99, 1000)
    kinds = mixed.kind_index(t)
    assert kinds[0] == PERIOD_KINDS.index("visible") and np.all(np.diff(kinds[kinds != kinds[0]]) != 99)


def test_weights_ramp_smoothly_and_stay_in_range():
    s = Scenario.from_name("mixed", 60.0)
    t = np.linspace(0, 60, 6001)
    w = s.weight(t, "fully_occluded")
    p = next(p for p in s.periods if p.kind == "fully_occluded")
    assert np.all((w >= 0) & (w <= 1))
    assert np.all(w[(t > p.start_s + 0.8) & (t < p.end_s - 0.8)] == 1.0)
    assert np.all(w[(t < p.start_s) | (t > p.end_s)] == 0.0)
    assert np.abs(np.diff(w)).max() < 0.05  # no jumps at 100 Hz
    assert np.all(Scenario.from_name("fully_occluded", 10.0).weight(t[:100], "fully_occluded") == 1.0)


def test_scenario_files_and_their_errors(tmp_path):
    good = tmp_path / "desk.json"
    good.write_text(json.dumps({"periods": [{"kind": "visible", "duration_s": 5}, {"kind": "out_of_view", "duration_s": 2.5}]}))
    s = Scenario.from_argument(str(good), None)
    assert s.name == "desk" and s.duration_s == 7.5 and s.periods[1].start_s == 5.0
    cases = {
        '{"periods": [{"kind": "hidden", "duration_s": 3}]}': "periods[0].kind: 'hidden'",
        '{"periods": [{"kind": "visible", "duration_s": -1}]}': "periods[0].duration_s",
        '{"periods": []}': "non-empty list 'periods'",
        "not json": "not a JSON scenario file",
    }
    for text, message in cases.items():
        bad = tmp_path / "bad.json"
        bad.write_text(text)
        with pytest.raises(ScenarioError, match=message.replace("[", r"\[").replace("]", r"\]")) as info:
            Scenario.from_file(bad)
        assert str(bad) in str(info.value)
    with pytest.raises(ScenarioError, match="unknown scenario"):
        Scenario.from_argument("cave", 10.0)


def test_users_are_deterministic_and_plausible():
    assert User.from_index(7) == User.from_index(7)
    users = [User.from_index(i) for i in range(200)]
    lengths = np.array([u.hand_length_mm for u in users])
    breadths = np.array([u.hand_breadth_mm for u in users])
    assert 170 < np.median(lengths) < 190 and lengths.min() >= 160 and lengths.max() <= 215
    assert np.corrcoef(lengths, breadths)[0, 1] > 0.7
    assert len({round(u.hand_length_mm, 6) for u in users}) > 150
    assert User.from_index(3, "left").shoulder_mm[0] > 0 > User.from_index(3, "right").shoulder_mm[0]


def test_arm_chain_keeps_segment_lengths_and_places_the_hand():
    user = User.from_index(1)
    arm = user.arm()
    rng = np.random.default_rng(0)
    targets = np.array([0.0, 40.0, 450.0]) + rng.normal(0, 60, (200, 3))
    pose = arm.solve(targets, rng.uniform(-0.5, 0.5, 200), rng.uniform(-0.5, 0.5, 200))
    np.testing.assert_allclose(np.linalg.norm(pose.elbow - pose.shoulder, axis=-1), arm.upper_arm_mm, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(pose.wrist - pose.elbow, axis=-1), arm.forearm_mm, rtol=1e-9)
    reachable = np.linalg.norm(targets - pose.shoulder, axis=-1) < 0.97 * arm.reach_mm
    np.testing.assert_allclose(pose.wrist[reachable], targets[reachable], atol=1e-9)
    for rot in (pose.forearm_rotation, pose.upper_arm_rotation):
        np.testing.assert_allclose(np.swapaxes(rot, -1, -2) @ rot, np.broadcast_to(np.eye(3), rot.shape), atol=1e-12)
        np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    # Zero roll: the palm (forearm +Z) faces the camera (-z), as far as the forearm allows.
    assert np.all(pose.forearm_rotation[:, 2, 2] < 0)


@pytest.mark.parametrize("side", cv.SIDES)
def test_hand_hangs_off_the_forearm_through_the_wrist(side):
    user = User.from_index(2, side)
    model = user.hand_model()
    rng = np.random.default_rng(1)
    pose = user.arm().solve(np.array([0.0, 40.0, 450.0]) + rng.normal(0, 40, (50, 3)), 0.2, rng.uniform(-0.4, 0.4, 50))
    wrist = np.column_stack([rng.uniform(-0.8, 1.2, 50), rng.uniform(-0.8, 0.2, 50)])
    dofs = hand_dofs(pose, np.zeros((50, 20)), wrist, model)
    kin = forward_kinematics(dofs, model)
    np.testing.assert_allclose(kin.rotations[:, cv.FOREARM], pose.forearm_rotation, atol=1e-12)
    np.testing.assert_allclose(kin.joints[:, cv.WRIST], pose.wrist, atol=1e-9)
    # Positive wrist flexion turns the fingers towards the palm side of the forearm.
    flexed = wrist + [0.3, 0.0]
    before = kin.joints[:, cv.HD_INDEX["middle_tip"]]
    after = forward_kinematics(hand_dofs(pose, np.zeros((50, 20)), flexed, model), model).joints[:, cv.HD_INDEX["middle_tip"]]
    assert np.all(np.sum((after - before) * pose.forearm_rotation[:, :, 2], axis=-1) > 0)


def test_scenario_survives_its_metadata_round_trip():
    from handfusion.sim.scenarios import Scenario

    scenario = Scenario.from_name("mixed", 90.0)
    assert Scenario.from_dict(scenario.to_dict()) == scenario
