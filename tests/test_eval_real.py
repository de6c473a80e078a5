"""evaluate-real on unlabelled real frames, its gesture check, and bad input to estimate-depth / evaluate-real."""

from __future__ import annotations

import json

import numpy as np
import pytest

from handfusion import conventions as cv
from handfusion.camera import CameraIntrinsics
from handfusion.sensors.depth.eval_real import digits_extended, gesture_agrees, joints_on_surface, read_annotations
from handfusion.sim.motion import GESTURES

from conftest import shared_data

pytest.importorskip("onnxruntime")

SR305 = "476.007,476.007,313.683,242.755"


def _write_png(path, counts):
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(counts, np.uint16)).save(path)


def _dofs(gesture: str) -> np.ndarray:
    d = np.zeros(cv.N_DOF)
    d[cv.ARTICULATION] = GESTURES[gesture]
    return d


def test_digits_extended_and_gestures_on_the_simulator_library():
    assert digits_extended(_dofs("open")).all()
    assert not digits_extended(_dofs("fist")).any()
    np.testing.assert_array_equal(digits_extended(_dofs("count_2")), [False, True, True, False, False])
    np.testing.assert_array_equal(
        digits_extended(np.stack([_dofs("open"), _dofs("point")])), [[True] * 5, [False, True, False, False, False]]
    )
    assert gesture_agrees(1, digits_extended(_dofs("spread"))) and not gesture_agrees(1, digits_extended(_dofs("count_2")))
    assert gesture_agrees(2, digits_extended(_dofs("count_2")))
    assert not gesture_agrees(2, digits_extended(_dofs("count_3"))) and not gesture_agrees(2, digits_extended(_dofs("open")))
    assert gesture_agrees(0, digits_extended(_dofs("open"))) is None


def test_annotations_are_read_and_a_bad_line_is_named(tmp_path):
    p = tmp_path / "annotations.txt"
    p.write_text("20210326-230536 1 0 1 0\n20210326-230610 1 1 0 0\n\n20210326-231510 0 1 1 0\n")
    notes = read_annotations(p)
    assert notes["20210326-230536"].side == "right" and notes["20210326-230610"].side == "left"
    assert notes["20210326-231510"].left and notes["20210326-231510"].right and notes["20210326-231510"].gesture == 0
    p.write_text("a 1 0 1 0\nb 1 x 1 0\n")
    with pytest.raises(ValueError, match=r"annotations.txt:2"):
        read_annotations(p)


def test_joints_on_the_surface_need_valid_depth_near_their_front():
    intr = CameraIntrinsics(64, 48, 60.0, 60.0, 31.5, 23.5)
    depth = np.zeros(intr.shape)
    depth[:, :32] = 500.0  # the left half of the image sees a wall at 500 mm
    z = np.array([510.0, 545.0, 510.0, 400.0])
    x = np.array([-100.0, -100.0, 100.0, -80.0])  # the third joint projects onto the empty half
    joints = np.column_stack([x, np.zeros(4), z])
    radii = np.full(4, 10.0)
    # front = z - r: 500 (on it), 535 (35 mm behind: not), on no depth (not), 390 (110 mm in front: not)
    np.testing.assert_array_equal(joints_on_surface(depth, intr, joints, radii), [True, False, False, False])


def test_a_joint_on_a_narrow_surface_counts_where_a_quarter_of_its_disc_is_that_surface():
    """A fingertip's disc reaches past the finger's end, a far finger is narrower than the disc:
    the joint lies on the surface though most of its disc sees the background; a joint beside the
    finger (a sliver of it in the disc) does not."""
    intr = CameraIntrinsics(64, 48, 60.0, 60.0, 31.5, 23.5)
    depth = np.full(intr.shape, 900.0)  # a wall 400 mm behind
    depth[:, 30:33] = 500.0  # a finger 3 px wide at 500 mm, columns 30-32
    r = 40.0  # mm: 4.8 px at 500 mm, a disc 9-10 px across
    z = 500.0 + r
    u = np.array([31.0, 35.5, 37.0])  # on the finger's axis; its disc's edge on it; beside it
    joints = np.column_stack([(u - intr.cx) / intr.fx * z, np.zeros(3), np.full(3, z)])
    on = joints_on_surface(depth, intr, joints, np.full(3, r))
    disc = np.hypot(*np.meshgrid(np.arange(64) - 31.0, np.arange(48) - 24.0)) <= r * intr.fx / z
    assert np.median(depth[disc]) == 900.0  # the disc's median is the wall: the median would fail it
    np.testing.assert_array_equal(on, [True, False, False])


@pytest.fixture(scope="module")
def sr305_run(tmp_path_factory):
    root = shared_data("sr305_depth")
    pngs = sorted(root.glob("*/*.png"))
    if not pngs:
        pytest.skip(f"no PNGs under {root}")
    from handfusion.sensors.depth.cli import main

    out = tmp_path_factory.mktemp("real")
    rc = main(
        [
            "evaluate-real",
            *map(str, pngs),
            "--intrinsics",
            SR305,
            "--depth-unit",
            "0.125",
            "--json",
            str(out / "r.json"),
            "--overlay",
            str(out / "ov"),
        ]
    )
    return rc, json.loads((out / "r.json").read_text()), out, pngs


def test_eval_real_on_the_sr305_frames(sr305_run):
    """The figures evaluate-real reaches on the reference frames (README: found 19/19, median E3D
    2.5 mm against the network's 5.0, 95.2 % of joints on the surface, the checked gesture agreeing)."""
    rc, s, out, pngs = sr305_run
    assert rc == 0
    assert s["found"] == s["frames"] == len(pngs)
    assert s["e3d_mm"]["median"] <= 4.0  # the target
    assert s["e3d_mm"]["median"] < s["e3d_network_mm"]["median"]  # the fit explains the points better
    assert s["on_surface"] >= 0.88 and s["on_surface"] > s["on_surface_network"]
    assert s["bones_within_20pct"] >= 0.75
    for name, seq in s["sequences"].items():
        if seq["gesture"] in (1, 2):
            assert seq["agrees"], f"{name}: {seq}"
    assert sum(s["crop_source"].values()) == s["found"]
    assert len(list((out / "ov").glob("*.png"))) == len(pngs)
    assert len(s["per_frame"]) == len(pngs) and all(np.isfinite(f["e3d_mm"]) for f in s["per_frame"])
    # Each sequence's hand calibrated from the network's joints: an adult's, near the template.
    assert set(s["hands"]) == set(s["sequences"])
    assert all(0.8 <= h["ratio_to_template"] <= 1.25 for h in s["hands"].values())


def test_eval_real_reads_left_hands_from_the_annotations(tmp_path, capsys):
    """A left-hand sequence (the annotation says so) of mirrored real frames is estimated as a left
    hand, and comes out as the right-hand original does: the same found frames, digits and verdict."""
    root = shared_data("sr305_depth")
    notes = read_annotations(root / "annotations.txt")
    seq = next(
        (
            d
            for d in sorted(root.iterdir())
            if d.is_dir() and d.name in notes and notes[d.name].gesture == 1 and notes[d.name].side == "right"
        ),
        None,
    )
    if seq is None:
        pytest.skip("no right-hand open-palm sequence in the reference frames")
    from handfusion.sensors.depth.cli import main
    from handfusion.sensors.depth.files import read_depth_png

    pngs = sorted(seq.glob("*.png"), key=lambda p: int(p.stem))[:3]
    mirrored, original = [], []
    for p in pngs:
        mirrored.append(tmp_path / "mirror-0001" / p.name)
        original.append(tmp_path / "original-0001" / p.name)
        _write_png(mirrored[-1], read_depth_png(p)[:, ::-1])
        _write_png(original[-1], read_depth_png(p))
    (tmp_path / "annotations.txt").write_text("mirror-0001 1 1 0 0\noriginal-0001 1 0 1 0\n")
    fx, fy, cx, cy = (float(v) for v in SR305.split(","))
    assert main(["evaluate-real", *map(str, original), "--intrinsics", SR305, "--json", str(tmp_path / "r.json")]) == 0
    # The mirrored image needs the mirrored principal point (u -> W - 1 - u).
    assert (
        main(
            [
                "evaluate-real",
                *map(str, mirrored),
                "--intrinsics",
                f"{fx},{fy},{639 - cx},{cy}",
                "--json",
                str(tmp_path / "l.json"),
            ]
        )
        == 0
    )
    right = json.loads((tmp_path / "r.json").read_text())["sequences"]["original-0001"]
    s = json.loads((tmp_path / "l.json").read_text())
    left = s["sequences"]["mirror-0001"]
    assert left["side"] == "left" and right["side"] == "right"
    assert s["found"] == 3
    assert left["agrees"] == right["agrees"]
    assert np.allclose(left["extended_share"], right["extended_share"])
    assert "left hand" in capsys.readouterr().out


def test_eval_real_cli_on_synthetic_frames(tmp_path, capsys):
    from handfusion.sensors.depth.cli import main
    from handfusion.sensors.depth.synth import SceneConfig, frame_rng, synth_frame

    frames = [synth_frame(frame_rng(2024, i), SceneConfig.test()) for i in range(2)]
    intr = frames[0].intrinsics
    paths = [tmp_path / "seq" / f"{i}.png" for i in range(2)]
    for p, fr in zip(paths, frames):
        _write_png(p, fr.depth)
    icli = f"{intr.fx},{intr.fy},{intr.cx},{intr.cy}"
    rc = main(
        [
            "evaluate-real",
            *map(str, paths),
            "--intrinsics",
            icli,
            "--depth-unit",
            str(intr.depth_unit_mm),
            "--json",
            str(tmp_path / "s.json"),
            "--overlay",
            str(tmp_path / "ov"),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "2 frames: hand found in 2" in text and "E3D" in text and "E2D" in text
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["found"] == 2 and s["sequences"]["seq"]["gesture"] is None and s["gesture_agreement"] is None
    assert len(list((tmp_path / "ov").glob("*.png"))) == 2
    (tmp_path / "annotations.txt").write_text("seq one 0 1 0\n")
    assert main(["evaluate-real", *map(str, paths), "--intrinsics", icli]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "annotations.txt:1" in err[0]


# --------------------------------------------------------------------------- bad input


@pytest.fixture(scope="module")
def frame_png(tmp_path_factory):
    from handfusion.sensors.depth.synth import SceneConfig, frame_rng, synth_frame

    fr = synth_frame(frame_rng(2024, 0), SceneConfig.test())
    path = tmp_path_factory.mktemp("bad") / "f.png"
    _write_png(path, fr.depth)
    return path, fr


@pytest.mark.parametrize("command", ["estimate-depth", "evaluate-real"])
@pytest.mark.parametrize(
    "args, says",
    [
        (["--intrinsics", "287.26,287.26,313.7,242.8"], "principal point"),  # a 640x480 camera's for 320x240 frames
        (["--intrinsics", "2,2,159.5,119.5"], "field of view"),
        (["--intrinsics", "1e6,1e6,159.5,119.5"], "field of view"),
        (["--intrinsics", "287.26,287.26,159.5,119.5", "--depth-unit", "125"], "depth-unit"),  # 1000x too large
        (["--intrinsics", "287.26,287.26,159.5,119.5", "--depth-unit", "0.000125"], "depth-unit"),  # 1000x too small
    ],
)
def test_bad_cameras_and_depth_units_end_in_one_line(frame_png, tmp_path, capsys, command, args, says):
    from handfusion.sensors.depth.cli import main

    path, _ = frame_png
    out = ["-o", str(tmp_path / "x.npz")] if command == "estimate-depth" else []
    assert main([command, str(path), *args, *out]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0] and str(path) in err[0], err
    assert not (tmp_path / "x.npz").exists()


def test_all_invalid_and_saturated_frames_are_no_hand_with_a_reason(tmp_path, capsys):
    from handfusion.sensors.depth.cli import main

    paths = [tmp_path / "zero.png", tmp_path / "saturated.png"]
    _write_png(paths[0], np.zeros((240, 320)))
    _write_png(paths[1], np.full((240, 320), 65535))
    assert (
        main(["estimate-depth", *map(str, paths), "-o", str(tmp_path / "x.npz"), "--intrinsics", "287.26,287.26,159.5,119.5"])
        == 0
    )
    text = capsys.readouterr().out
    assert "hand found in 0" in text and "no valid depth in the frame (2 frames)" in text
    assert main(["evaluate-real", *map(str, paths), "--intrinsics", "287.26,287.26,159.5,119.5"]) == 0
    assert "hand found in 0" in capsys.readouterr().out


def test_the_estimator_names_a_wrong_scale_instead_of_estimating_it(frame_png):
    from dataclasses import replace

    from handfusion.hand.model import default_hand
    from handfusion.sensors.depth.estimator import DepthPoseEstimator, hand_size_ratio

    est = DepthPoseEstimator.default()
    _, fr = frame_png
    intr = fr.intrinsics
    assert est.estimate(fr.depth, intr).hand_found
    for unit in (intr.depth_unit_mm * 1000.0, intr.depth_unit_mm / 1000.0):
        pose = est.estimate(fr.depth, intr, depth_unit_mm=unit)
        assert not pose.hand_found and "depth unit" in pose.reason, pose.reason
    # 10x off: the hand is out of range or of no hand's size; never a hand at the wrong scale.
    for unit in (intr.depth_unit_mm * 10.0, intr.depth_unit_mm / 10.0):
        pose = est.estimate(fr.depth, intr, depth_unit_mm=unit)
        assert not pose.hand_found, (unit, pose.reason)
    # A window of a larger image may have its principal point outside it; one an image away may not.
    pose = est.estimate(fr.depth, replace(intr, cx=2.5 * intr.width))
    assert not pose.hand_found and "principal point" in pose.reason
    pose = est.estimate(fr.depth, replace(intr, fx=1.0, fy=1.0))
    assert not pose.hand_found and "field of view" in pose.reason
    joints = default_hand().rest_joints + [0.0, 0.0, 500.0]
    assert hand_size_ratio(joints) == pytest.approx(1.0)
    assert hand_size_ratio(joints * 0.01) < 0.5 and hand_size_ratio(joints * 100.0) > 2.0
