"""Real human motion: the Qualisys TSV reader, its bad-input errors, the hand, arm and finger
trajectories from markers, and a session simulated from them (the real recording in
../shared/data/dfki_mocap, skipped when absent)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handfusion import conventions as cv
from handfusion.hand.kinematics import forward_kinematics
from handfusion.io.joint_files import InputError
from handfusion.io.qualisys import load_markers
from handfusion.io.recording import read_recording
from handfusion.sim.motion import PALM_TO_CAMERA
from handfusion.sim.recorded_motion import CAMERA_WRIST_MM, load_motion, marker_roles
from handfusion.sim.scenarios import Scenario
from handfusion.sim.session_motion import SessionMotion
from handfusion.sim.users import User

from conftest import shared_data

NAMES = (
    "hand_top",
    "hand_left",
    "hand_right",
    "thumb_middle",
    "index_middle",
    "index_tip",
    "right_elbow",
    "right_shoulder",
    "pillow",
    "middle_middle",
    "middle_tip",
)


def _truth(n: int, rate: float):
    """A known motion of user 0's right hand: DOFs ``(n, N_DOF)`` with the index finger bending
    (straight at the start), the hand turning slowly, the wrist neutral."""
    t = np.arange(n) / rate
    dofs = np.zeros((n, cv.N_DOF))
    bend = 0.5 - 0.5 * np.cos(2 * np.pi * 0.25 * t)
    dofs[:, cv.DOF_INDEX["index_mcp_flexion"]] = 1.0 * bend
    dofs[:, cv.DOF_INDEX["index_pip_flexion"]] = 1.2 * bend
    dofs[:, cv.DOF_INDEX["index_dip_flexion"]] = 0.8 * bend
    dofs[:, cv.GLOBAL_TRANSLATION] = np.column_stack([100 + 50 * np.sin(t), 200 + 0 * t, 300 + 20 * t])
    dofs[:, cv.GLOBAL_ROTATION] = Rotation.from_euler(
        "xyz", np.column_stack([0.3 * np.sin(0.7 * t), 0.2 * t, 0.4 * np.cos(t)])
    ).as_rotvec()
    return t, dofs


def _markers(dofs, model):
    """``(n, 11, 3)`` mm: :data:`NAMES` placed on the hand as the reader reads them (the proximal pair
    one wrist radius dorsal of the wrist centre, the finger markers on the PIP and tip centres)."""
    kin = forward_kinematics(dofs, model)
    hand, wrist = kin.rotations[:, cv.HAND], kin.translations[:, cv.HAND]
    r = model.radii[cv.HG_INDEX["palm_back"]]
    local = lambda p: wrist + hand @ np.asarray(p, float)  # noqa: E731
    c = lambda name: kin.centres[:, cv.HG_INDEX[name]]  # noqa: E731
    elbow = wrist - 250.0 * hand[:, :, 1]
    shoulder = elbow - 280.0 * np.array([0.0, 0.6, 0.8])
    pillow = np.broadcast_to([500.0, 0.0, 0.0], wrist.shape)
    return np.stack(
        [
            local([0, 60, -r]),
            local([20, 0, -r]),
            local([-20, 0, -r]),
            c("thumb_middle"),
            c("index_bottom"),
            c("index_top"),
            elbow,
            shoulder,
            pillow,
            c("middle_bottom"),
            c("middle_top"),
        ],
        axis=1,
    )


def _write_tsv(path, positions, rate=100.0, names=NAMES, time_s=None, blank=(), frame_time=True):
    """A Qualisys-style 3D TSV of ``positions (n, M, 3)`` mm; ``blank`` (frame, marker) cells left empty;
    without ``frame_time``, as older exports: no column row, no Frame and Time columns."""
    n = len(positions)
    time_s = np.arange(n) / rate if time_s is None else time_s
    header = [
        f"NO_OF_FRAMES\t{n}",
        "NO_OF_CAMERAS\t7",
        f"NO_OF_MARKERS\t{len(names)}",
        f"FREQUENCY\t{rate:g}",
        "DATA_INCLUDED\t3D",
        "MARKER_NAMES\t" + "\t".join(names),
        "Frame\tTime\t" + "\t".join(f"{m} {a}" for m in names for a in "XYZ") + "\t",
    ]
    if not frame_time:
        header.pop()
    rows = []
    for i in range(n):  # rows of a text file
        cells = [f"{v:.3f}" for v in positions[i].ravel()]
        for frame, marker in blank:
            if frame == i:
                cells[3 * marker : 3 * marker + 3] = ["", "", ""]
        rows.append((f"{i + 1}\t{time_s[i]:.5f}\t" if frame_time else "") + "\t".join(cells))
    path.write_text("\n".join(header + rows) + "\n")
    return path


@pytest.fixture(scope="module")
def truth():
    t, dofs = _truth(800, 100.0)
    return t, dofs, _markers(dofs, User.from_index(0).hand_model())


def test_reader_takes_marker_names_from_the_header_and_bridges_short_dropouts(tmp_path, truth):
    _, _, pos = truth
    path = _write_tsv(tmp_path / "m.tsv", pos, blank=[(k, 5) for k in (*range(100, 130), 0, 1, 2)])
    rec = load_markers(path, required=("index_tip", "hand_top"))
    assert rec.names == ("index_tip", "hand_top") and rec.rate_hz == 100.0 and rec.positions.shape == (800, 2, 3)
    np.testing.assert_allclose(rec.marker("hand_top"), pos[:, 0], atol=1e-3)
    assert [(g.marker, round(g.start_s, 2), round(g.duration_s, 2)) for g in rec.gaps] == [
        ("index_tip", 0.0, 0.03),
        ("index_tip", 1.0, 0.31),
    ]
    np.testing.assert_allclose(rec.marker("index_tip"), pos[:, 5], atol=3.0)  # bridged by a straight line


@pytest.mark.parametrize(
    "change, message",
    [
        ("missing_marker", "line 6: MARKER_NAMES lacks index_tip"),
        ("long_dropout", "line 108: index_tip: lost for 150 frames"),
        ("dropout_at_end", "line 608: index_tip: lost for 200 frames, to the end (bridged only within 1 s)"),
        ("never_seen", "line 8: index_tip: never tracked"),
        ("clock", "line 58: Time: 0.45 s does not follow 0.49 s"),
        ("metres", "(the coordinates must be millimetres)"),
        ("text", "line 11: hand_left Y: 'abc' is not a number"),
        ("short_row", "line 13: 20 fields, expected 35"),
    ],
)
def test_bad_motion_files_are_named_in_one_line(tmp_path, truth, change, message):
    _, _, pos = truth
    names, time_s, blank, scale = NAMES, None, (), 1.0
    if change == "missing_marker":
        names = tuple("index_tap" if n == "index_tip" else n for n in NAMES)
    if change == "long_dropout":
        blank = [(k, 5) for k in range(100, 250)]
    if change == "dropout_at_end":
        blank = [(k, 5) for k in range(600, 800)]
    if change == "never_seen":
        blank = [(k, 5) for k in range(800)]
    if change == "clock":
        time_s = np.arange(800) / 100.0
        time_s[50] = 0.45
    if change == "metres":
        scale = 1e-3
    path = _write_tsv(tmp_path / "bad.tsv", pos * scale, names=names, time_s=time_s, blank=blank)
    lines = path.read_text().splitlines()
    if change == "text":
        cells = lines[10].split("\t")
        cells[6] = "abc"
        lines[10] = "\t".join(cells)
    if change == "short_row":
        lines[12] = "\t".join(lines[12].split("\t")[:20])
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as err:
        if change == "missing_marker":
            load_markers(path, required=("hand_top", "index_tip"))
        else:
            load_markers(path, required=tuple(n for n in NAMES if n != "pillow"))
    text = str(err.value)
    assert "\n" not in text and str(path) in text and message in text, text


def test_hand_arm_and_finger_trajectories_come_back_from_known_markers(tmp_path, truth):
    t, dofs, pos = truth
    path = _write_tsv(tmp_path / "m.tsv", pos)
    roles = marker_roles(path, "left")
    assert roles["side"] == "right" and roles["index"] == ("index_middle", "index_tip") and "ring" not in roles
    user = User.from_index(0)
    motion = load_motion(path, SessionMotion.draw(user, Scenario.from_name("visible", 7.9), np.random.default_rng(0)), roles)
    assert motion.forearm_mm == pytest.approx(250.0, abs=0.5) and motion.upper_arm_mm == pytest.approx(280.0, abs=0.5)
    sample = motion.sample(t[:790])
    inner = slice(50, 740)  # the low-pass filter's ends aside
    for dof in ("index_mcp_flexion", "index_pip_flexion", "index_dip_flexion"):
        np.testing.assert_allclose(sample.dofs[inner, cv.DOF_INDEX[dof]], dofs[inner, cv.DOF_INDEX[dof]], atol=0.02)
    np.testing.assert_allclose(sample.dofs[inner][:, cv.WRIST_DOFS], 0.0, atol=0.02)
    # One rigid transform into the camera frame: the mean hand pose faces the camera, the mean wrist in front.
    kin = forward_kinematics(sample.dofs, user.hand_model())
    mean = Rotation.from_matrix(kin.rotations[:, cv.HAND]).mean().as_matrix()
    assert np.degrees(Rotation.from_matrix(mean @ PALM_TO_CAMERA.T).magnitude()) < 2.0
    np.testing.assert_allclose(sample.arm.wrist.mean(axis=0), CAMERA_WRIST_MM, atol=5.0)
    # Relative motion is the recording's: the wrist's path length and the hand's turn.
    true_kin = forward_kinematics(dofs[:790], user.hand_model())
    steps = lambda w: np.linalg.norm(np.diff(w[inner], axis=0), axis=1).sum()  # noqa: E731
    assert steps(sample.arm.wrist) == pytest.approx(steps(true_kin.translations[:, cv.HAND]), rel=0.02)
    # The arm hangs from the wrist with constant segment lengths; the forearm follows the hand.
    np.testing.assert_allclose(np.linalg.norm(sample.arm.wrist - sample.arm.elbow, axis=1), 250.0, atol=0.5)
    np.testing.assert_allclose(np.linalg.norm(sample.arm.elbow - sample.arm.shoulder, axis=1), 280.0, atol=0.5)
    assert motion.user.forearm_mm == motion.forearm_mm and np.linalg.norm(motion.gravity) == pytest.approx(9.80665)


def test_another_recording_a_left_arm_at_60_hz_in_an_older_layout_reads_alike(tmp_path):
    t, dofs = _truth(480, 60.0)
    model = User.from_index(2, "left").hand_model()
    pos = _markers(dofs, model)
    names = tuple(n.replace("right_", "left_") for n in NAMES)
    order = np.random.default_rng(1).permutation(len(names))  # any marker order
    path = _write_tsv(tmp_path / "left.tsv", pos[:, order], rate=60.0, names=tuple(names[i] for i in order), frame_time=False)
    roles = marker_roles(path, "right")
    assert roles["side"] == "left" and roles["elbow"] == "left_elbow"
    motion = load_motion(
        path, SessionMotion.draw(User.from_index(2, "left"), Scenario.from_name("visible", 7.9), np.random.default_rng(0)), roles
    )
    assert motion.side == "left" and motion.time_s[1] == pytest.approx(1 / 60)
    sample = motion.sample(t[:470], model)
    inner = slice(30, 440)
    for dof in ("index_mcp_flexion", "index_pip_flexion"):
        np.testing.assert_allclose(sample.dofs[inner, cv.DOF_INDEX[dof]], dofs[inner, cv.DOF_INDEX[dof]], atol=0.02)
    np.testing.assert_allclose(sample.dofs[inner][:, cv.WRIST_DOFS], 0.0, atol=0.02)


@pytest.mark.slow
def test_simulate_motion_command_writes_a_session_and_names_bad_files(tmp_path, truth):
    _, _, pos = truth
    path = _write_tsv(tmp_path / "m.tsv", pos[:300])
    run = lambda *a: subprocess.run([sys.executable, "-m", "handfusion.cli", *a], capture_output=True, text=True)  # noqa: E731
    out = run("simulate", "--motion", str(path), "-o", str(tmp_path / "s.mcap"), "--quiet")
    assert out.returncode == 0, out.stderr
    rec = read_recording(tmp_path / "s.mcap")
    assert rec.metadata["motion"]["file"] == "m.tsv" and rec.metadata["scenario"]["name"] == "recorded"
    assert len(rec["imu/hand"].timestamps) == 299 and rec.metadata["user"]["forearm_mm"] == pytest.approx(250.0, abs=0.5)
    bad = _write_tsv(tmp_path / "bad.tsv", pos[:300], names=tuple("elbow_x" if n == "right_elbow" else n for n in NAMES))
    out = run("simulate", "--motion", str(bad), "-o", str(tmp_path / "b.mcap"), "--quiet")
    assert out.returncode == 2 and "bad.tsv" in out.stderr and "elbow" in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_a_session_of_the_real_recording_is_simulated_and_evaluated(tmp_path):
    recording = shared_data("dfki_mocap") / "recording.tsv"
    scenario = tmp_path / "short.json"
    scenario.write_text(
        json.dumps(
            {"name": "short", "periods": [{"kind": "visible", "duration_s": 24}, {"kind": "fully_occluded", "duration_s": 6}]}
        )
    )
    run = lambda *a: subprocess.run([sys.executable, "-m", "handfusion.cli", *a], capture_output=True, text=True)  # noqa: E731
    out = run("simulate", "--motion", str(recording), "--scenario", str(scenario), "-o", str(tmp_path / "real.mcap"), "--quiet")
    assert out.returncode == 0, out.stderr
    out = run(
        "evaluate",
        str(tmp_path / "real.mcap"),
        "--json",
        str(tmp_path / "e.json"),
        "--quiet",
        "--depth-cache",
        str(tmp_path / "c"),
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "e.json").read_text())
    visible = summary["scenarios"]["visible"]
    assert visible["depth"]["mpjpe_root_mm"] < 40 and visible["fused"]["mpjpe_root_mm"] < 40
    occluded = summary["scenarios"]["fully_occluded"]
    assert occluded["depth"] is None or occluded["depth"]["frames"] < 60  # the board slides in over 0.8 s
    assert occluded["glove_imu"]["frames"] == occluded["fused"]["frames"] > 300 and occluded["glove_imu"]["wrist_mm"] > 0
    (real,) = summary["motion_sessions"].values()
    assert (
        real["motion"]["file"] == "recording.tsv" and real["motion"]["shoulder"] == "recorded" and real["motion"]["bridged_gaps"]
    )


@pytest.mark.slow
def test_evaluate_reports_a_real_motion_session_beside_the_synthetic_ones(tmp_path, truth):
    _, _, pos = truth
    motion = _write_tsv(tmp_path / "m.tsv", pos[:400])
    run = lambda *a: subprocess.run([sys.executable, "-m", "handfusion.cli", *a], capture_output=True, text=True)  # noqa: E731
    assert run("simulate", "-o", str(tmp_path / "s.mcap"), "--duration", "3", "--quiet").returncode == 0
    out = run(
        "evaluate",
        str(tmp_path / "s.mcap"),
        "--motion",
        str(motion),
        "--motion-shoulder",
        "fixed",
        "--benchmark-dir",
        str(tmp_path / "b"),
        "--json",
        str(tmp_path / "e.json"),
        "--quiet",
        "--serial",
        "--no-depth-cache",
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "e.json").read_text())
    assert summary["sessions"] == ["s"]  # the synthetic table is the synthetic session's alone
    ((name, real),) = summary["motion_sessions"].items()
    assert name == "motion_m_fixed_user0_seed101" and real["motion"]["file"] == "m.tsv" and real["motion"]["shoulder"] == "fixed"
    assert "real motion, motion_m_fixed_user0_seed101:" in out.stdout and "visible fused mpjpe_root" in out.stdout
    bad = run(
        "evaluate", str(tmp_path / "s.mcap"), "--motion", str(tmp_path / "none.tsv"), "--benchmark-dir", str(tmp_path / "b")
    )
    assert bad.returncode == 2 and "none.tsv: no such motion file" in bad.stderr
