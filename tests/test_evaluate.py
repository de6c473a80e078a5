"""Session evaluation: per-scenario metrics of every method, the null rule, JSON and the command."""

import json
import subprocess
import sys

import numpy as np
import pytest

from handfusion import conventions as cv
from handfusion.eval.sessions import SessionResult, format_summary, joint_jitter, summarise
from handfusion.fusion.poses import METHODS, FusedTrack
from handfusion.hand.kinematics import forward_kinematics
from handfusion.sim.scenarios import PERIOD_KINDS


def _result(n=120, seed=0) -> SessionResult:
    """Truth from FK; each method = truth + a known offset; depth has no output in the second half."""
    rng = np.random.default_rng(seed)
    dofs = np.zeros((n, cv.N_DOF))
    dofs[:, 2] = 450.0
    dofs[:, cv.ARTICULATION] = rng.uniform(0.0, 0.6, (n, len(cv.ARTICULATION)))
    dofs[:, cv.WRIST_DOFS] = rng.uniform(-0.3, 0.3, (n, 2))
    joints = forward_kinematics(dofs).joints
    period = np.where(np.arange(n) < n // 2, PERIOD_KINDS.index("visible"), PERIOD_KINDS.index("fully_occluded"))
    methods = {}
    for k, m in enumerate(METHODS):
        d, j = dofs.copy(), joints + np.array([k + 1.0, 0.0, 0.0])  # method k is off by k+1 mm in x
        d[:, cv.ARTICULATION] += 0.01 * (k + 1)
        d[:, cv.WRIST_DOFS] -= 0.02 * (k + 1)
        methods[m] = (d, j)
    methods["depth"][0][n // 2 :] = np.nan
    methods["depth"][1][n // 2 :] = np.nan
    z = np.zeros((n, cv.N_HD_JOINTS))
    track = FusedTrack(np.arange(n) / 60.0, dofs, joints, np.zeros_like(dofs), z, np.full((n, 3), 1 / 3), z, methods)
    return SessionResult("synthetic", period, joints, dofs, track)


def test_summary_scores_each_method_and_nulls_what_has_no_output():
    summary = summarise([_result()])
    visible, occluded = summary["scenarios"]["visible"], summary["scenarios"]["fully_occluded"]
    for k, m in enumerate(METHODS):
        if m in ("glove", "glove_calibrated"):
            assert visible[m]["mpjpe_mm"] is None  # a glove alone has no place in space
        else:
            assert visible[m]["mpjpe_mm"] == pytest.approx(k + 1.0)
            assert visible[m]["mpjpe_pa_mm"] == pytest.approx(0.0, abs=1e-6)  # a pure shift aligns away
        assert visible[m]["angle_median_rad"] == pytest.approx(0.01 * (k + 1))
        if m in ("glove_imu", "fused"):  # the methods with the forearm IMU
            assert visible[m]["wrist_angle_median_rad"] == pytest.approx(0.02 * (k + 1))
        else:
            assert visible[m]["wrist_angle_median_rad"] is None
    assert occluded["depth"] is None and occluded["fused"]["frames"] == 60
    assert summary["frames"] == {"visible": 60, "fully_occluded": 60, "all": 120}
    json.dumps(summary)  # JSON-able as it is
    table = format_summary(summary)
    assert "(no output)" in table and "fused" in table and "wrist" in table


def test_fused_is_compared_with_each_modality_on_that_modalitys_frames():
    summary = summarise([_result()])
    fused_off = METHODS.index("fused") + 1.0
    depth = summary["like_for_like"]["all"]["depth"]
    assert depth["frames"] == 60  # depth has output in the first half only
    assert depth["mpjpe_mm"] == pytest.approx((fused_off, METHODS.index("depth") + 1.0))
    assert depth["table2_worst_median_rad"] == pytest.approx((0.01 * fused_off, 0.01 * (METHODS.index("depth") + 1)))
    assert summary["like_for_like"]["all"]["glove"]["mpjpe_mm"] is None  # angles only
    assert summary["like_for_like"]["all"]["glove"]["frames"] == 120
    assert "depth" not in summary["like_for_like"]["fully_occluded"]
    assert "on the frames that modality has output" in format_summary(summary)


def test_jitter_is_the_joints_acceleration_and_a_constant_offset_adds_none():
    # Constant velocity: no acceleration.  A frame stepping out by 2 mm and back: 4 mm at it, 2 either side.
    line = np.linspace(0.0, 100.0, 7)[:, None, None] * np.ones((1, cv.N_HD_JOINTS, 3)) / np.sqrt(3.0)
    np.testing.assert_allclose(joint_jitter(line)[1:-1], 0.0, atol=1e-12)
    bump = np.zeros((5, cv.N_HD_JOINTS, 3))
    bump[2, :, 0] = 2.0
    np.testing.assert_allclose(joint_jitter(bump), [np.nan, 2.0, 4.0, 2.0, np.nan])
    result = _result()
    summary = summarise([result])
    visible = summary["scenarios"]["visible"]
    truth = summary["truth_jitter_mm"]["visible"]  # frames 1-59 (0 has no frame before it)
    assert truth == pytest.approx(joint_jitter(result.truth_joints)[1:60].mean()) and truth > 0
    for m in METHODS:  # each method is the truth shifted by a constant
        if m in ("glove", "glove_calibrated"):
            assert "jitter_mm" not in visible[m]  # angles only
        elif m == "depth":  # no output from frame 60 on, so frame 59 has no jitter
            assert visible[m]["jitter_mm"] == pytest.approx(joint_jitter(result.truth_joints)[1:59].mean())
        else:
            assert visible[m]["jitter_mm"] == pytest.approx(truth)
    assert "jitter" in format_summary(summary) and "(truth)" in format_summary(summary)


def test_table2_joints_are_reported_with_mean_median_variance():
    m = summarise([_result()])["scenarios"]["all"]["fused"]
    assert set(m["table2"]) == {"Index Top", "Middle Bottom", "Ring Top", "Pinky Bottom", "Thumb Bottom"}
    assert m["table2"]["Index Top"]["median_rad"] == pytest.approx(0.05)
    assert m["table2"]["Index Top"]["var_rad2"] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.slow
def test_evaluate_command_on_a_short_session(tmp_path):
    session = tmp_path / "s.mcap"
    run = lambda *a: subprocess.run([sys.executable, "-m", "handfusion.cli", *a], capture_output=True, text=True)  # noqa: E731
    assert run("simulate", "-o", str(session), "--duration", "6", "--quiet").returncode == 0
    cache = ("--depth-cache", str(tmp_path / "cache"))
    out = run(
        "evaluate", str(session), "--json", str(tmp_path / "e.json"), "--report", str(tmp_path / "report"), "--quiet", *cache
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "e.json").read_text())
    assert set(summary["scenarios"]["all"]) == set(METHODS)
    assert summary["scenarios"]["all"]["fused"]["mpjpe_mm"] < 60
    assert (tmp_path / "report" / "index.html").exists()
    assert len(list((tmp_path / "cache").glob("s-*.npz"))) == 1
    # A re-run takes the kept depth estimates: the same figures.
    again = run("evaluate", str(session), "--json", str(tmp_path / "again.json"), "--quiet", *cache)
    assert again.returncode == 0, again.stderr
    assert json.loads((tmp_path / "again.json").read_text())["scenarios"] == summary["scenarios"]
    # The shipped glove model named as a file is the default's: the same figures.
    from handfusion.sensors.glove.model import NORMALISED_MODEL_PATH

    named = run(
        "evaluate",
        str(session),
        "--glove-model",
        str(NORMALISED_MODEL_PATH),
        "--json",
        str(tmp_path / "n.json"),
        "--quiet",
        *cache,
    )
    assert named.returncode == 0, named.stderr
    assert json.loads((tmp_path / "n.json").read_text())["scenarios"] == summary["scenarios"]
    (tmp_path / "not_a_model.npz").write_text("no")
    bad_model = run("evaluate", str(session), "--glove-model", str(tmp_path / "not_a_model.npz"), "--quiet", *cache)
    assert bad_model.returncode == 2 and "not_a_model.npz" in bad_model.stderr and "Traceback" not in bad_model.stderr
    bad = run("evaluate", str(tmp_path / "missing.mcap"))
    assert bad.returncode == 2 and "missing.mcap" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.slow
def test_a_reader_that_stops_early_costs_neither_the_files_nor_the_exit_code(tmp_path):
    session = tmp_path / "s.mcap"
    cmd = [sys.executable, "-m", "handfusion.cli"]
    assert subprocess.run([*cmd, "simulate", "-o", str(session), "--duration", "3", "--quiet"]).returncode == 0
    evaluate = subprocess.Popen(
        [*cmd, "evaluate", str(session), "--json", str(tmp_path / "e.json"), "--quiet", "--no-depth-cache"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    evaluate.stdout.readline()  # `| head -1`: one line, then the pipe closes
    evaluate.stdout.close()
    assert evaluate.wait(timeout=300) == 0
    stderr = evaluate.stderr.read().decode()
    assert "Traceback" not in stderr and "BrokenPipe" not in stderr, stderr
    assert "fused" in json.loads((tmp_path / "e.json").read_text())["scenarios"]["all"]
