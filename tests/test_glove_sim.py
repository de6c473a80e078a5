import json
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from handfusion import conventions as cv
from handfusion.hand.model import default_hand
from handfusion.sim.glove import (
    BEND_SIGN,
    N_SENSORS,
    GloveAdc,
    GloveNoise,
    GloveSimulator,
    GloveWear,
    Sensor,
    SensorFault,
    SensorLayout,
)
from handfusion.sim.motion import random_motion

from conftest import dofs_within_limits, rotvecs, translations, unit_poses

SIM = GloveSimulator()
HAND = default_hand()
FPS = 60.0


def still(n, pose=None):
    """``(n, N_DOF)`` a held pose and its 60 Hz timestamps."""
    pose = np.zeros(cv.N_DOF) if pose is None else pose
    return np.tile(pose, (n, 1)), np.arange(n) / FPS


def quiet(**noise):
    """The default glove with only the named noise terms switched on."""
    return replace(SIM, noise=replace(GloveNoise.none(), **noise))


# --------------------------------------------------------------------------- layout


def test_default_layout_has_the_reference_glove_sensors():
    layout = SensorLayout.default()
    assert len(layout) == N_SENSORS == 44
    regions = [s.region for s in layout.sensors]
    counts = {r: regions.count(r) for r in set(regions)}
    assert counts == {"index": 5, "middle": 5, "ring": 5, "pinky": 5, "abduction": 4, "thumb": 10, "back": 10}
    assert layout.weights.shape == (44, len(cv.ARTICULATION))
    # Every articulation DOF is seen by some sensor.
    assert np.all(np.abs(layout.weights).sum(0) > 0)
    # Abduction sensors respond to the difference of the neighbouring abductions.
    w = layout.weights[layout.index["abd_middle_ring"]]
    names = cv.ARTICULATION_NAMES
    assert w[names.index("ring_mcp_abduction")] == -w[names.index("middle_mcp_abduction")] != 0


def test_layout_round_trips_through_json():
    layout = SensorLayout.default()
    back = SensorLayout.from_dict(json.loads(json.dumps(layout.to_dict())))
    assert back == layout
    np.testing.assert_array_equal(back.weights, layout.weights)
    sim = GloveSimulator.from_dict(json.loads(json.dumps(SIM.to_dict())))
    assert sim == SIM


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(weights={"index_mcp_flexion": 0.0}), "non-zero weight"),
        (dict(weights={"wrist_flexion": 1.0}), "not an articulation DOF"),
        (dict(weights={"index_mcp_flexion": float("nan")}), "finite"),
        (dict(length_mm=0.0), "length_mm"),
        (dict(surface="inside"), "surface"),
        (dict(position_mm=(1.0, 2.0, 3.0)), "position_mm"),
        (dict(name=""), "name"),
    ],
)
def test_sensor_validation_says_what_is_wrong(change, message):
    base = SensorLayout.default().sensors[0].to_dict()
    with pytest.raises(ValueError, match=message):
        Sensor.from_dict({**base, **change})


def test_layout_validation_rejects_duplicates_and_bad_dicts():
    s = SensorLayout.default().sensors[0]
    with pytest.raises(ValueError, match="unique"):
        SensorLayout((s, s))
    with pytest.raises(ValueError, match="at least one"):
        SensorLayout(())
    with pytest.raises(ValueError, match="unknown keys"):
        SensorLayout.from_dict({"sensors": [{**s.to_dict(), "colour": "red"}]})
    with pytest.raises(ValueError, match="sensors"):
        SensorLayout.from_dict({"sensor": []})


def test_wear_round_trips_and_checks_its_size():
    wear = GloveWear.sample(np.random.default_rng(0))
    back = GloveWear.from_dict(json.loads(json.dumps(wear.to_dict())))
    np.testing.assert_array_equal(back.gain, wear.gain)
    np.testing.assert_array_equal(back.shift_mm, wear.shift_mm)
    with pytest.raises(ValueError, match="GloveWear"):
        SIM.clean_readings(np.zeros(cv.N_DOF), HAND, GloveWear.nominal(10))


# --------------------------------------------------------------------------- readings


def test_readings_are_float32_pf_and_deterministic_given_the_seed():
    dofs = random_motion(300, np.random.default_rng(0), fps=FPS)
    t = np.arange(300) / FPS
    wear = GloveWear.sample(np.random.default_rng(1))
    a = SIM.readings(dofs, HAND, wear, np.random.default_rng(2), t)
    b = SIM.readings(dofs, HAND, wear, np.random.default_rng(2), t)
    c = SIM.readings(dofs, HAND, wear, np.random.default_rng(3), t)
    assert a.shape == (300, 44) and a.dtype == np.float32
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, c)
    # Realistic values: tens of pF, within the converter's range, close to the clean response.
    assert 10.0 < a.min() and a.max() < SIM.adc.full_scale_pf
    clean = SIM.clean_readings(dofs, HAND, wear)
    assert np.abs(a - clean).mean() < 1.0


def test_different_wear_gives_different_readings_for_the_same_pose():
    rng = np.random.default_rng(4)
    pose = dofs_within_limits(rng.uniform(size=len(cv.ARTICULATION)))
    w1, w2 = GloveWear.sample(rng), GloveWear.sample(rng)
    c1, c2 = SIM.clean_readings(pose, HAND, w1), SIM.clean_readings(pose, HAND, w2)
    rel = np.abs(c1 - c2) / SIM.rest_capacitance_pf
    assert np.median(rel) > 0.02  # a few percent of C0: far above the noise
    dofs, t = still(60, pose)
    r1 = SIM.readings(dofs, HAND, w1, np.random.default_rng(5), t)
    r2 = SIM.readings(dofs, HAND, w2, np.random.default_rng(5), t)
    assert np.median(np.abs(r1 - r2).mean(0)) > 10 * SIM.noise.white_pf


@settings(max_examples=25, deadline=None)
@given(unit_poses, st.integers(0, 1))
def test_clean_readings_increase_with_the_flexion_under_them(unit, which):
    # Sweep every flexion DOF from its lower to its upper limit from a random base pose.
    base = dofs_within_limits(unit[0])
    wear = GloveWear.sample(np.random.default_rng(int(unit[1, 0] * 1000))) if which else None
    layout = SIM.layout
    for j, dof in enumerate(cv.ARTICULATION):
        if cv.DOFS[dof].kind != "flexion":
            continue
        sweep = np.tile(base, (24, 1))
        sweep[:, dof] = np.linspace(cv.DOF_LOWER[dof], cv.DOF_UPPER[dof], 24)
        c = SIM.clean_readings(sweep, HAND, wear)
        steps = np.diff(c, axis=0) * BEND_SIGN[j]  # thumb flexions bend with negative angles
        assert np.all(steps >= -1e-9), cv.DOF_NAMES[dof]
        on_joint = layout.weights[:, j] > 0.5
        assert np.all(steps[:, on_joint] > 0), cv.DOF_NAMES[dof]


def test_bigger_hands_stretch_the_sensors_more():
    bent = dofs_within_limits(np.full(len(cv.ARTICULATION), 0.6))
    small, large = default_hand(length_mm=170, breadth_mm=75), default_hand(length_mm=205, breadth_mm=95)
    swing = {}
    for name, hand in (("small", small), ("large", large)):
        c = SIM.clean_readings(np.stack([np.zeros(cv.N_DOF), bent]), hand)
        swing[name] = c[1] - c[0]
    idx = SIM.layout.index["index_pip"]
    assert swing["large"][idx] > 1.2 * swing["small"][idx]


def test_cross_talk_makes_a_neighbour_respond_slightly():
    # index_dip carries no weight on the PIP; only its neighbour index_pip_dip does.
    layout = SIM.layout
    i, k = layout.index["index_dip"], layout.index["index_pip_dip"]
    pip = cv.ARTICULATION_NAMES.index("index_pip_flexion")
    assert layout.weights[i, pip] == 0 and layout.weights[k, pip] > 0
    assert SIM.cross_talk_matrix[i, k] > 0
    poses = np.zeros((2, cv.N_DOF))
    poses[1, cv.DOF_INDEX["index_pip_flexion"]] = 1.5
    with_ct = np.diff(SIM.clean_readings(poses, HAND), axis=0)[0]
    without = np.diff(replace(SIM, cross_talk=0.0).clean_readings(poses, HAND), axis=0)[0]
    assert without[i] == 0.0
    assert 0.0 < with_ct[i] < 0.05 * with_ct[k]
    assert np.allclose(np.diag(SIM.cross_talk_matrix), 1.0)
    off = SIM.cross_talk_matrix - np.eye(44)
    assert (off > 0).mean() < 0.15  # sparse: only neighbours


def test_saturation_clips_at_the_converter_range_and_readings_are_quantised():
    adc = GloveAdc(full_scale_pf=50.0, bits=16)
    sim = replace(SIM, adc=adc)
    dofs = random_motion(600, np.random.default_rng(6), fps=FPS)
    r = sim.readings(dofs, HAND, GloveWear.sample(np.random.default_rng(7)), np.random.default_rng(8), np.arange(600) / FPS)
    assert r.max() == np.float32(50.0) and r.min() >= 0.0
    assert (r == np.float32(50.0)).mean() > 0.05  # big sensors sit at full scale
    codes = r.astype(float) / adc.lsb_pf
    np.testing.assert_allclose(codes, np.rint(codes), atol=1e-3)


def test_drift_grows_over_time():
    sim = quiet(drift_per_sqrt_min=0.015)
    dofs, t = still(int(60 * FPS) + 1)
    wear = GloveWear.nominal()
    clean = sim.clean_readings(dofs[0], HAND, wear)
    drift = np.stack([sim.readings(dofs, HAND, wear, np.random.default_rng(s), t) - clean for s in range(20)])
    drift /= SIM.rest_capacitance_pf  # fraction of C0: comparable across sensors
    at_1s, at_60s = drift[:, int(FPS)].var(), drift[:, -1].var()
    assert at_60s > 20 * at_1s
    # Random walk: std at 60 s ~ 1.5 % of C0 (quantisation is far below).
    assert 0.012 < np.sqrt(at_60s) < 0.018


def test_warm_up_raises_the_readings_after_donning():
    sim = quiet()
    wear = replace(GloveWear.nominal(), warmup=np.full(44, 0.01))
    dofs, t = still(2)
    t = np.array([0.0, 600.0])
    r = sim.readings(dofs, HAND, wear, np.random.default_rng(0), t).astype(float)
    clean = sim.clean_readings(dofs[0], HAND, wear)
    np.testing.assert_allclose(r[0], clean, atol=SIM.adc.lsb_pf)
    np.testing.assert_allclose(r[1], clean * (1 + 0.01 * (1 - np.exp(-600 / 180))), atol=SIM.adc.lsb_pf)


def test_white_noise_has_the_configured_statistics():
    sim = quiet(white_pf=0.05)
    dofs, t = still(3000, dofs_within_limits(np.full(len(cv.ARTICULATION), 0.4)))
    wear = replace(GloveWear.sample(np.random.default_rng(9)), warmup=np.zeros(44))
    noise = sim.readings(dofs, HAND, wear, np.random.default_rng(10), t) - sim.clean_readings(dofs[0], HAND, wear)
    assert abs(noise.mean()) < 0.005
    np.testing.assert_allclose(noise.std(0), 0.05, rtol=0.08)
    # White: neighbouring samples uncorrelated.
    assert abs(np.mean(noise[1:] * noise[:-1]) / noise.var()) < 0.05


def test_the_same_pose_reads_differently_at_another_time_or_wear():
    pose = dofs_within_limits(np.full(len(cv.ARTICULATION), 0.3))
    dofs, t = still(int(120 * FPS), pose)
    wear = GloveWear.sample(np.random.default_rng(11), donned_s=-5.0)
    r = SIM.readings(dofs, HAND, wear, np.random.default_rng(12), t).astype(float)
    early, late = r[: int(FPS)].mean(0), r[-int(FPS) :].mean(0)
    # Averaged over a second the white noise is 0.006 pF; drift and warm-up move far more.
    assert np.median(np.abs(late - early)) > 0.2
    other = SIM.readings(dofs[:60], HAND, GloveWear.sample(np.random.default_rng(13)), np.random.default_rng(12), t[:60])
    assert np.median(np.abs(other.mean(0) - r[:60].mean(0))) > 0.5


def test_readings_lag_behind_fast_motion():
    sim = quiet(creep=0.05, creep_tau_s=0.6)
    dofs, t = still(120)
    dofs[60:, cv.DOF_INDEX["index_pip_flexion"]] = 1.5
    r = sim.readings(dofs, HAND, GloveWear.nominal(), np.random.default_rng(0), t)[:, SIM.layout.index["index_pip"]]
    clean = sim.clean_readings(dofs, HAND)[:, SIM.layout.index["index_pip"]]
    step = clean[-1] - clean[0]
    assert 0.9 * step < r[60] - r[0] < 0.99 * step  # most at once, the rest creeps in
    assert abs(r[-1] - clean[-1]) < 0.01 * step


def test_a_linear_calibration_from_one_wear_fails_on_another():
    rng = np.random.default_rng(14)
    n = int(90 * FPS)
    dofs = random_motion(n, rng, fps=FPS)
    t = np.arange(n) / FPS
    target = dofs[:, cv.ARTICULATION]
    wears = [GloveWear.sample(rng) for _ in range(2)]
    feats = [SIM.readings(dofs, HAND, w, rng, t).astype(float) for w in wears]

    half = n // 2
    x = feats[0][:half]
    mean, std = x.mean(0), x.std(0)
    design = lambda f: np.column_stack([(f - mean) / std, np.ones(len(f))])  # noqa: E731
    a = design(x)
    coef = np.linalg.solve(a.T @ a + 1e-2 * np.eye(a.shape[1]), a.T @ target[:half])

    def rms(f, rows):
        return np.sqrt(np.mean((design(f[rows]) @ coef - target[rows]) ** 2))

    same_wear = rms(feats[0], slice(half, None))
    other_wear = rms(feats[1], slice(half, None))
    assert same_wear < 0.15  # rad: once calibrated the glove tracks the hand (drift included)
    assert other_wear > 2.0 * same_wear


def test_faults_from_a_time_on():
    dofs = random_motion(240, np.random.default_rng(15), fps=FPS)
    t = np.arange(240) / FPS
    wear = GloveWear.sample(np.random.default_rng(16))
    faults = (
        SensorFault("index_pip", 1.0, "stuck"),
        SensorFault(5, 2.0, "dead"),
        SensorFault("thumb_ip", 0.5, "saturated", end_s=1.5),
        SensorFault("ring_dip", 3.0, "stuck", value_pf=12.3),
    )
    ok = SIM.readings(dofs, HAND, wear, np.random.default_rng(17), t)
    bad = SIM.readings(dofs, HAND, wear, np.random.default_rng(17), t, faults=faults)
    ix = SIM.layout.index
    assert np.all(bad[60:, ix["index_pip"]] == ok[59, ix["index_pip"]])
    assert np.all(bad[120:, 5] == 0.0) and np.array_equal(bad[:120, 5], ok[:120, 5])
    during = (t >= 0.5) & (t < 1.5)
    assert np.all(bad[during, ix["thumb_ip"]] == np.float32(SIM.adc.full_scale_pf))
    assert np.array_equal(bad[~during, ix["thumb_ip"]], ok[~during, ix["thumb_ip"]])
    np.testing.assert_allclose(bad[180:, ix["ring_dip"]], 12.3, atol=SIM.adc.lsb_pf)
    untouched = [i for i in range(44) if i not in (ix["index_pip"], 5, ix["thumb_ip"], ix["ring_dip"])]
    assert np.array_equal(bad[:, untouched], ok[:, untouched])
    with pytest.raises(ValueError, match="no sensor"):
        SIM.readings(dofs, HAND, wear, np.random.default_rng(0), t, faults=(SensorFault("elbow", 1.0),))


@settings(max_examples=30, deadline=None)
@given(unit_poses, translations, rotvecs, hnp.arrays(float, 2, elements=st.floats(-1.0, 0.2)))
def test_readings_depend_on_the_articulation_only(unit, translation, rotvec, wrist):
    wear = GloveWear.sample(np.random.default_rng(18))
    plain = dofs_within_limits(unit)
    moved = dofs_within_limits(unit, translation, rotvec)
    moved[..., cv.WRIST_DOFS] = wrist
    np.testing.assert_array_equal(SIM.clean_readings(plain, HAND, wear), SIM.clean_readings(moved, HAND, wear))


@settings(max_examples=30, deadline=None)
@given(unit_poses, st.integers(0, 2**32 - 1))
def test_readings_stay_on_the_converter_grid(unit, seed):
    dofs = dofs_within_limits(unit)
    r = SIM.readings(dofs, HAND, GloveWear.sample(np.random.default_rng(seed)), np.random.default_rng(seed), np.arange(4) / FPS)
    assert np.all((r >= 0) & (r <= np.float32(SIM.adc.full_scale_pf)))
    codes = r.astype(float) / SIM.adc.lsb_pf
    np.testing.assert_allclose(codes, np.rint(codes), atol=1e-2)


# --------------------------------------------------------------------------- fitted to the smart-textile glove

TEXTILE = GloveSimulator.smart_textile()


def _benchmark_motion(user, seconds=20.0, rate_hz=18.0):
    """``(dofs, hand model)`` of ``User.from_index(user)`` replaying one trajectory, as every subject
    of ``benchmark-glove --simulated`` does."""
    from handfusion.sim.scenarios import Scenario
    from handfusion.sim.session_motion import SessionMotion
    from handfusion.sim.users import User

    person = User.from_index(user)
    model = person.hand_model()
    motion = SessionMotion.draw(person, Scenario.from_name("visible", seconds), np.random.default_rng(7))
    return motion.sample(np.arange(int(seconds * rate_hz)) / rate_hz, model).dofs, model


def _swing(readings):
    return np.percentile(readings, 98, axis=0) - np.percentile(readings, 2, axis=0)


def test_the_smart_textile_preset_spreads_users_as_the_real_subjects_do():
    # docs/simulator.md: the real subjects' swings are 1 : 0.80 : 0.60 of one another (log sd 0.25
    # over subjects, ddof 1), the same on every sensor: on the sensors whose noise is under 2 % of
    # their range the readings' sd ratio spreads by 0.002-0.003 (log sd) over them.
    from handfusion.sim.glove import WearSpread

    rng = np.random.default_rng(3)
    logs = []
    for user in range(200):  # each user's own hand, one wear
        dofs, model = _benchmark_motion(user)
        wear = GloveWear.sample(rng, TEXTILE.n_sensors, WearSpread.smart_textile())
        logs.append(np.log(_swing(TEXTILE.clean_readings(dofs, model, wear))))
    common = np.median(np.array(logs) - logs[0], axis=1)
    assert np.std(common, ddof=1) == pytest.approx(0.25, abs=0.02)
    # Two wears of one hand: one gain for every sensor, where the default glove's differ by 12 %.
    dofs, model = _benchmark_motion(0)
    for glove, spread, low, high in ((TEXTILE, WearSpread.smart_textile(), 0.0, 0.005), (SIM, WearSpread(), 0.1, 0.3)):
        a, b = (glove.clean_readings(dofs, model, GloveWear.sample(rng, glove.n_sensors, spread)).std(axis=0) for _ in "ab")
        ratio = np.log(b / a)
        assert low <= np.std(ratio - np.median(ratio)) < high


def test_the_smart_textile_rest_level_moves_with_the_swing():
    # docs/simulator.md: subjects of gain 0.8 and 0.6 move each sensor's rest level by (g - 1) times
    # its height above a pivot: the two moves correlate at 0.9996-0.9998 over the sensors, one twice
    # the other, and what the gain leaves is 0.02-0.04 % of the level (0.08-0.11 % from one pair).
    from handfusion.sim.glove import WearSpread

    dofs, model = _benchmark_motion(0)
    rng = np.random.default_rng(4)
    wear = GloveWear.sample(rng, TEXTILE.n_sensors, WearSpread.smart_textile())

    def rest(glove, g):
        scaled = GloveWear(wear.gain * g, wear.offset, wear.prestrain, wear.shift_mm, wear.warmup)
        return np.percentile(glove.clean_readings(dofs, model, scaled), 2, axis=0)

    d08, d06 = rest(TEXTILE, 0.8) - rest(TEXTILE, 1.0), rest(TEXTILE, 0.6) - rest(TEXTILE, 1.0)
    assert np.corrcoef(d08, d06)[0, 1] > 0.999
    assert np.median(d06 / d08) == pytest.approx(2.0, rel=0.05)
    assert np.all(d08 < 0)  # a looser fit lowers every rest level, as it lowers every swing
    # The default glove's pre-strain does not follow the gain: its rest levels move far less.
    assert np.median(np.abs(rest(SIM, 0.8) - rest(SIM, 1.0))) < 0.5 * np.median(np.abs(d08))
    # Two wears as drawn: the rest level above C0 (after cross-talk) scales with the swing, and what
    # it leaves is as small as on the real glove; the default glove's offsets leave percents.
    for glove, spread, low, high in ((TEXTILE, WearSpread.smart_textile(), 0.0, 0.0011), (SIM, WearSpread(), 0.01, 0.1)):
        pivot = glove.cross_talk_matrix @ glove.rest_capacitance_pf
        a, b = (glove.clean_readings(dofs, model, GloveWear.sample(rng, glove.n_sensors, spread)) for _ in "ab")
        g = np.median(b.std(axis=0) / a.std(axis=0))
        level_a, level_b = (np.percentile(r, 2, axis=0) for r in (a, b))
        assert low <= np.std(((level_b - pivot) - g * (level_a - pivot)) / level_a) < high
