"""The depth hand-pose estimator: localisation, voting, the shipped model, bad frames, the CLI, real frames."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

torch = pytest.importorskip("torch")

from handfusion import conventions as cv  # noqa: E402
from handfusion.camera import CameraIntrinsics  # noqa: E402
from handfusion.io.recording import read_recording  # noqa: E402
from handfusion.sensors.depth.crop import CropConfig, crop_hand, locate_hand, palm_centre_from_joints  # noqa: E402
from handfusion.sensors.depth.estimator import DEFAULT_WEIGHTS, DepthPoseEstimator  # noqa: E402
from handfusion.sensors.depth.synth import N_TEST_USERS, SceneConfig, frame_rng, synth_frame  # noqa: E402
from handfusion.sensors.depth.voting import dense_vote, mean_shift, mean_shift_loops, pixel_votes  # noqa: E402
from handfusion.sim.depth import Occluder, capture, render  # noqa: E402

from conftest import shared_data  # noqa: E402

#: The shipped model's MPJPE on 500 held-out test frames (evaluate-depth) is 6.8 mm (median 4.9 mm)
#: over the frames it finds a hand in (11.4 mm from the votes alone, before the pose refiner); the
#: bound on a handful of frames leaves room for their spread.
MPJPE_BOUND_MM = 20.0


@pytest.fixture(scope="module")
def estimator():
    torch.set_num_threads(1)
    if not DEFAULT_WEIGHTS.exists():
        pytest.fail(f"the shipped weights {DEFAULT_WEIGHTS} are missing")
    return DepthPoseEstimator.default()


@pytest.fixture(scope="module")
def test_frames():
    return [synth_frame(frame_rng(2024, i), SceneConfig.test()) for i in range(8)]


def test_palm_centre_from_joints_matches_eq4():
    from handfusion.hand.kinematics import forward_kinematics
    from handfusion.hand.mapping import palm_centre
    from handfusion.sim.motion import random_motion
    from handfusion.sim.users import User

    model = User.from_index(3).hand_model()
    kin = forward_kinematics(random_motion(20, np.random.default_rng(1)), model)
    eq4 = palm_centre(kin.centres, kin.rotations[:, cv.HAND], kin.translations[:, cv.HAND], model)
    assert np.linalg.norm(palm_centre_from_joints(kin.joints) - eq4, axis=-1).max() < 6.0


def test_localisation_and_crop_find_the_hand(test_frames):
    for fr in test_frames[:4]:
        assert fr.user < N_TEST_USERS
        depth_mm = fr.depth.astype(np.float32) * np.float32(fr.intrinsics.depth_unit_mm)
        blob = locate_hand(depth_mm, fr.intrinsics)
        assert blob is not None
        assert np.linalg.norm(blob.centre - fr.palm) < 80.0
        crop = crop_hand(depth_mm, fr.intrinsics, blob.centre)
        assert crop.image.shape == (128, 128) and crop.points.shape == (32, 32, 3)
        assert crop.image.min() >= -1.0 and crop.image.max() <= 1.0
        assert crop.valid.sum() > 30
        # The hand's pixels lie within the cube about the centre.
        assert np.abs(crop.points[crop.valid]).max() <= 2.0 * CropConfig().half_mm
        # The joints project into the crop near where the grid says.
        grid = crop.grid_from_pixels(fr.intrinsics.project(fr.palm), 32)
        assert np.all(np.abs(grid - 15.5) < 16.0)


def test_localisation_finds_nothing_in_empty_or_wall_frames():
    intr = CameraIntrinsics.sr300_like()
    assert locate_hand(np.zeros(intr.shape, np.float32), intr) is None
    from handfusion.sim.users import User

    model = User.from_index(1).hand_model()
    behind = np.zeros((len(model.centre_names), 3))
    behind[:, 2] = -500.0
    wall = render(behind, model, intr, [Occluder.plane([0, 0, 600.0], [0.1, 0.0, -1.0])]).depth_mm
    assert locate_hand(wall, intr) is None


def test_mean_shift_recovers_a_known_point_exactly():
    rng = np.random.default_rng(0)
    target = np.array([12.5, -40.0, 510.0])
    offsets = rng.normal(0.0, 6.0, (50, 3))
    cluster = np.concatenate([target + offsets, target - offsets])  # symmetric about the target
    outliers = rng.uniform(-1.0, 1.0, (40, 3)) * 100.0 + target + [300.0, 0.0, 0.0]  # > bandwidth away
    votes = np.concatenate([cluster, outliers])[None].repeat(2, axis=0).astype(np.float32)
    # The heaviest votes start the search (as near a joint, where the 3D heat map peaks).
    w = np.concatenate([np.full(100, 1.0), rng.uniform(0.0, 0.9, 40)])[None].repeat(2, axis=0).astype(np.float32)
    w[1, 100:] = 0.0
    res = mean_shift(votes, w, max_votes=None)
    np.testing.assert_allclose(res.joints, [target, target], atol=1e-3)
    np.testing.assert_allclose(mean_shift_loops(votes, w), res.joints, atol=1e-3)
    assert res.support[1] == pytest.approx(1.0)


@given(st.integers(0, 10_000), st.floats(0.02, 1.0), st.sampled_from([256, 40, None]), st.integers(1, 5))
def test_dense_vote_is_mean_shift_of_all_pixel_votes_bit_for_bit(seed, valid_share, max_votes, n_start):
    """The estimator's vote forms only the kept votes; its modes and statistics are those of
    ``mean_shift(*pixel_votes(...))``, whether the votes are cut to ``max_votes`` or not."""
    rng = np.random.default_rng(seed)
    j, s = cv.N_HD_JOINTS, 32
    hm2 = rng.uniform(-0.2, 1.2, (j, s, s)).astype(np.float32)
    hm3 = rng.uniform(-0.2, 1.2, (j, s, s)).astype(np.float32)
    vec = rng.normal(0.0, 1.0, (j, 3, s, s)).astype(np.float32)
    vec[:, :, 0, 0] = 0.0  # a zero offset vector: the norm's floor
    points = rng.normal(0.0, 60.0, (s, s, 3)).astype(np.float32)
    valid = rng.random((s, s)) < valid_share
    want = mean_shift(*pixel_votes(hm2, hm3, vec, points, valid, 80.0), n_start, 10, 40.0, max_votes)
    got = dense_vote(hm2, hm3, vec, points, valid, 80.0, n_start, 10, 40.0, max_votes)
    for name in ("joints", "density", "total", "spread", "support"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)


def test_voting_with_ideal_maps_recovers_the_joints(test_frames):
    from handfusion.sensors.depth.training import collate, dense_targets, training_sample

    sample = training_sample(frame_rng(5, 0), SceneConfig.test(), CropConfig())
    batch = collate([sample])
    hm2, hm3, vec, _ = dense_targets(batch["points"], batch["valid"], batch["joints"], batch["grid"])
    votes, w = pixel_votes(hm2[0].numpy(), hm3[0].numpy(), vec[0].numpy(), sample[0].points, sample[0].valid)
    res = mean_shift(votes, w)
    reachable = w.max(1) > 0
    assert reachable.sum() >= 15
    np.testing.assert_allclose(res.joints[reachable], sample[1][reachable], atol=1e-2)


def test_folded_network_computes_what_the_trained_one_does():
    from handfusion.sensors.depth.network import DenseRegressionNet, for_inference
    from handfusion.sensors.depth.runtime import NetConfig

    torch.manual_seed(0)
    net = DenseRegressionNet(NetConfig(stem=8, width=16, levels=(16, 24), stacks=2))
    for m in net.modules():  # batch norms with statistics of their own, not the identity they start as
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    net.eval()
    folded = for_inference(net)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    x = torch.rand(3, 1, 64, 64)
    with torch.inference_mode():
        ref = net(x)
        out = folded(x.contiguous(memory_format=torch.channels_last))
    assert len(out) == len(ref) == 2
    for a, b in zip(ref, out):
        torch.testing.assert_close(b.contiguous(), a, atol=1e-4, rtol=1e-4)


def test_onnx_runtime_runs_the_shipped_network_as_torch_does(estimator, test_frames):
    pytest.importorskip("onnxruntime")
    assert estimator.backend == "onnxruntime", estimator.backend_note
    plain = DepthPoseEstimator(torch.load(DEFAULT_WEIGHTS, weights_only=True))  # no export given: torch
    assert plain.backend == "torch"
    for f in test_frames[:4]:
        a, b = estimator.estimate(f.depth, f.intrinsics), plain.estimate(f.depth, f.intrinsics)
        assert a.hand_found == b.hand_found
        np.testing.assert_allclose(a.joints, b.joints, atol=0.01)
        np.testing.assert_allclose(a.confidence, b.confidence, atol=1e-4)


@pytest.mark.slow
def test_an_export_of_other_weights_is_not_run(tmp_path):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    from handfusion.sensors.depth.network import DenseRegressionNet, export_onnx, weights_fingerprint
    from handfusion.sensors.depth.runtime import NetConfig, OnnxMaps
    from handfusion.sensors.depth.training import TrainConfig, weights_payload

    config = TrainConfig(net=NetConfig(stem=8, width=16, levels=(16, 24)))
    torch.manual_seed(1)
    net = DenseRegressionNet(config.net).eval()
    path = export_onnx(net, tmp_path / "tiny.onnx")
    x = np.random.default_rng(0).random((3, 1, 128, 128), np.float32)
    with torch.inference_mode():
        expected = net(torch.from_numpy(x))[-1].numpy()
    np.testing.assert_allclose(OnnxMaps(path, weights_fingerprint(net.state_dict()))(x), expected, atol=1e-4)
    assert DepthPoseEstimator(weights_payload(net, config, {}, None), onnx=path).backend == "onnxruntime"

    with torch.no_grad():
        next(net.parameters()).add_(0.01)  # the weights move on; the export stays behind
    with pytest.raises(ValueError, match="other weights"):
        OnnxMaps(path, weights_fingerprint(net.state_dict()))
    stale = DepthPoseEstimator(weights_payload(net, config, {}, None), onnx=path)
    assert stale.backend == "torch" and "other weights" in stale.backend_note


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 30), st.integers(1, 30), st.floats(0.0, 1.0), st.integers(0, 2**31))
def test_the_window_median_is_numpys_nanmedian(n, m, nan_share, seed):
    from handfusion.sensors.depth.confidence import _row_nanmedian

    rng = np.random.default_rng(seed)
    x = np.round(rng.uniform(300.0, 700.0, (n, m)), 0)  # rounded: ties
    x[rng.random(x.shape) < nan_share] = np.nan
    with warnings.catch_warnings():  # all-NaN rows
        warnings.simplefilter("ignore", RuntimeWarning)
        expected = np.nanmedian(x, axis=1)
    np.testing.assert_array_equal(_row_nanmedian(x), expected)


def test_observed_depth_is_the_median_of_the_valid_window_inside_the_image():
    from handfusion.sensors.depth.confidence import _observed_depth

    intr = CameraIntrinsics.sr300_like()
    rng = np.random.default_rng(3)
    depth = rng.uniform(300.0, 700.0, intr.shape).astype(np.float32)
    depth[rng.random(intr.shape) < 0.6] = 0.0
    uv = np.stack([rng.uniform(-4, intr.width + 4, 21), rng.uniform(-4, intr.height + 4, 21)], axis=1)
    uv[:4] = [[0, 0], [intr.width - 1, intr.height - 1], [1, intr.height - 2], [-3, 5]]  # corners, edges, outside
    z = rng.uniform(250.0, 800.0, 21)
    joints = np.stack([(uv[:, 0] - intr.cx) * z / intr.fx, (uv[:, 1] - intr.cy) * z / intr.fy, z], axis=1)
    joints[4] = np.nan
    obs, inside = _observed_depth(depth, intr, joints)
    for k in range(21):
        u, v = np.floor(uv[k] + 0.5).astype(int)
        seen = k != 4 and 0 <= u < intr.width and 0 <= v < intr.height
        assert inside[k] == seen
        window = depth[max(0, v - 2) : v + 3, max(0, u - 2) : u + 3] if seen else np.zeros(0)
        good = window[window > 0]
        expected = np.median(good) if good.size else np.nan
        np.testing.assert_allclose(obs[k], expected, rtol=1e-6, equal_nan=True)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31), st.floats(0.0, 1.0), st.sampled_from([np.float32, np.float64, np.uint16]))
def test_observed_depth_is_its_numpy_form_bit_for_bit(seed, hole_share, dtype):
    from handfusion.sensors.depth.confidence import _observed_depth, _observed_depth_reference

    intr = CameraIntrinsics.sr300_like()
    rng = np.random.default_rng(seed)
    depth = np.round(rng.uniform(300.0, 700.0, intr.shape))  # rounded: ties in the windows
    depth[rng.random(intr.shape) < hole_share] = 0.0
    depth = depth.astype(dtype)
    joints = rng.normal([0.0, 0.0, 450.0], [250.0, 200.0, 300.0], (21, 3))  # some outside, some behind
    joints[0] = np.nan
    got, want = _observed_depth(depth, intr, joints), _observed_depth_reference(depth, intr, joints)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])


def test_shipped_model_accuracy_on_unseen_users(estimator, test_frames):
    errors, found = [], 0
    for fr in test_frames:
        pose = estimator.estimate(fr.depth, fr.intrinsics)
        assert pose.joints.shape == (21, 3) and pose.confidence.shape == (21,)
        assert np.all((pose.confidence >= 0) & (pose.confidence <= 1))
        assert set(pose.timings) >= {"crop", "network", "voting", "total"}
        if pose.hand_found:
            found += 1
            errors.append(np.linalg.norm(pose.joints - fr.joints, axis=1))
    assert found >= len(test_frames) - 1
    assert np.mean(errors) < MPJPE_BOUND_MM
    # Tracking: the previous pose as prior keeps the hand.
    fr = test_frames[0]
    first = estimator.estimate(fr.depth, fr.intrinsics)
    again = estimator.estimate(fr.depth, fr.intrinsics, previous=first)
    assert again.hand_found
    assert np.linalg.norm(again.joints - fr.joints, axis=1).mean() < MPJPE_BOUND_MM


def _bad_frames(intr):
    h, w = intr.shape
    nan = np.full((h, w), np.nan)
    partial_nan = np.full((h, w), np.nan)
    partial_nan[:5] = 4000.0
    return {
        "zeros": np.zeros((h, w), np.uint16),
        "nan": nan,
        "inf": np.full((h, w), np.inf),
        "saturated": np.full((h, w), 65535, np.uint16),
        "partial nan": partial_nan,
        "wrong shape": np.zeros((h + 1, w), np.uint16),
        "3d": np.zeros((2, h, w), np.uint16),
        "empty": np.zeros((0, 0), np.uint16),
        "bool": np.ones((h, w), bool),
        "complex": np.ones((h, w), complex),
        "object": np.full((h, w), None, dtype=object),
        "string": "not a frame",
        "none": None,
        "negative": np.full((h, w), -500.0),
    }


def test_bad_frames_give_no_hand_and_no_exception(estimator):
    intr = CameraIntrinsics.sr300_like()
    for name, frame in _bad_frames(intr).items():
        pose = estimator.estimate(frame, intr)
        assert not pose.hand_found, name
        assert np.all(pose.confidence == 0), name
        assert pose.joints.shape == (21, 3), name
    assert not estimator.estimate(np.zeros(intr.shape), "not intrinsics").hand_found
    assert not estimator.estimate(np.zeros(intr.shape), intr, depth_unit_mm=-1.0).hand_found
    # Clutter without a hand in view, and a batch with a bad frame inside.
    rng = np.random.default_rng(3)
    from handfusion.sim.users import User

    model = User.from_index(1).hand_model()
    behind = np.zeros((len(model.centre_names), 3))
    behind[:, 2] = -500.0
    wall = capture(render(behind, model, intr, [Occluder.plane([0, 0, 700.0], [0.0, 0.2, -1.0])]).depth_mm, intr, rng)
    assert not estimator.estimate(wall, intr).hand_found
    seq = estimator.estimate_batch(np.stack([wall, np.zeros(intr.shape, np.uint16)]), intr)
    assert seq.joints.shape == (2, 21, 3) and not seq.hand_found.any()


def _write_png(path, counts):
    from PIL import Image

    Image.fromarray(np.asarray(counts, np.uint16)).save(path)


def test_cli_estimate_depth_writes_npz(tmp_path, test_frames, capsys):
    from handfusion.sensors.depth.cli import main

    intr = test_frames[0].intrinsics
    paths = []
    for i, fr in enumerate(test_frames[:2]):
        paths.append(tmp_path / f"f{i}.png")
        _write_png(paths[-1], fr.depth)
    out = tmp_path / "out.npz"
    icli = f"{intr.fx},{intr.fy},{intr.cx},{intr.cy}"
    rc = main(
        [
            "estimate-depth",
            *map(str, paths),
            "-o",
            str(out),
            "--intrinsics",
            icli,
            "--depth-unit",
            str(intr.depth_unit_mm),
            "--overlay",
            str(tmp_path / "ov"),
        ]
    )
    assert rc == 0
    data = np.load(out)
    assert set(data.files) >= {"joints", "confidence", "hand_found", "frames"}
    assert data["joints"].shape == (2, 21, 3) and data["confidence"].shape == (2, 21) and data["hand_found"].shape == (2,)
    assert list(data["frames"]) == [str(p) for p in paths]
    assert data["hand_found"].all()
    assert np.linalg.norm(data["joints"][0] - test_frames[0].joints, axis=1).mean() < MPJPE_BOUND_MM
    assert len(list((tmp_path / "ov").glob("*.png"))) == 2

    bad = tmp_path / "broken.png"
    bad.write_text("not a png")
    capsys.readouterr()
    assert main(["estimate-depth", str(paths[0]), str(bad), "-o", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "broken.png" in err[0]
    assert not (tmp_path / "x.npz").exists()
    from PIL import Image

    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "rgb.png")
    assert main(["estimate-depth", str(tmp_path / "rgb.png"), "-o", str(tmp_path / "y.npz")]) == 2
    assert "rgb.png" in capsys.readouterr().err
    assert main(["estimate-depth", str(tmp_path / "missing.mcap"), "-o", str(tmp_path / "z.npz")]) == 2
    assert "missing.mcap" in capsys.readouterr().err


def test_cli_estimate_depth_on_a_recording(tmp_path):
    from handfusion.sensors.depth.cli import main
    from handfusion.sim.scenarios import Scenario
    from handfusion.sim.session import SessionConfig, simulate_session

    path = tmp_path / "s.mcap"
    simulate_session(SessionConfig(duration_s=0.4, scenario=Scenario.from_name("visible", 0.4), seed=2, user=4), path)
    out = tmp_path / "s.npz"
    assert main(["estimate-depth", str(path), "-o", str(out)]) == 0
    data = np.load(out)
    n = len(data["frames"])
    assert n == 12 and data["joints"].shape == (n, 21, 3) and data["confidence"].shape == (n, 21)
    from handfusion.io.recording import read_recording

    truth = read_recording(path)["truth/depth"]["joints"]
    found = data["hand_found"]
    assert found.mean() >= 0.75
    assert np.linalg.norm(data["joints"][found] - truth[found], axis=-1).mean() < MPJPE_BOUND_MM


def _sr305_sequences():
    """``{directory: (gesture label, [PNG paths in frame order])}`` of the real SR305 reference frames."""
    root = shared_data("sr305_depth")
    labels = {}
    notes = root / "annotations.txt"
    for line in notes.read_text().splitlines() if notes.exists() else []:
        parts = line.split()
        if len(parts) >= 2:
            labels[parts[0]] = int(parts[1])
    seqs = {
        d.name: (labels.get(d.name), sorted(d.glob("*.png"), key=lambda p: int(p.stem)))
        for d in sorted(root.iterdir())
        if d.is_dir()
    }
    seqs = {k: v for k, v in seqs.items() if v[1]}
    if not seqs:
        pytest.skip(f"no PNGs under {root}")
    return seqs


def test_real_sr305_frames(estimator):
    """Real camera frames: the hand is found in every frame, its joints lie on the seen surface,
    its bones have an adult hand's lengths, and the open palm (gesture 1: fingers stretched and
    apart) comes out with straighter fingers than the sequence of fingers apart but not stretched."""
    from handfusion.hand.angles import angles_from_joints
    from handfusion.hand.model import default_hand
    from handfusion.hand.reconstruction import phalange_lengths_from_joints
    from handfusion.sensors.depth.files import SR305_INTRINSICS, read_depth_png

    template = default_hand().phalange_lengths  # (5, 3) mm, an average adult hand
    gaps, finger_flexion = [], {}
    for _name, (label, pngs) in _sr305_sequences().items():
        flexion = []
        for path in pngs:  # every reference sequence shows one hand
            counts = read_depth_png(path)
            pose = estimator.estimate(counts, SR305_INTRINSICS, depth_unit_mm=0.125)
            assert pose.hand_found, f"{path}: no hand found ({pose.reason})"
            uv = SR305_INTRINSICS.project(pose.joints)
            assert np.all((uv >= 0) & (uv < [640, 480])), path
            depth = counts.astype(float) * 0.125
            u, v = np.rint(uv).astype(int).T
            seen = depth[v, u]
            ok = seen > 0
            gaps.append(np.abs(pose.joints[ok, 2] - seen[ok]))
            ratio = phalange_lengths_from_joints(pose.joints) / template
            # Adult phalanges are within about +-25 % of the average; one odd bone in a frame is allowed.
            assert 0.75 <= np.median(ratio) <= 1.3, f"{path}: phalanges {np.median(ratio):.2f}x an average hand's"
            assert np.mean((ratio > 0.5) & (ratio < 2.0)) >= 14 / 15, f"{path}: implausible phalanges {np.round(ratio, 2)}"
            angles = angles_from_joints(pose.joints[None], "fixed")[0]
            flexion.append(angles[cv.FLEXION][1:, 1:])  # the fingers' PIP and DIP flexion, rad
        finger_flexion[label] = np.median(flexion)
    assert np.median(np.concatenate(gaps)) < 30.0
    if 1 in finger_flexion:
        assert finger_flexion[1] < 0.35, f"open palm: median PIP/DIP flexion {finger_flexion[1]:.2f} rad"
        for label, value in finger_flexion.items():
            if label != 1:
                assert finger_flexion[1] < value, (
                    f"the open palm's fingers ({finger_flexion[1]:.2f} rad) no straighter than gesture {label}'s ({value:.2f})"
                )


def test_a_left_hand_is_the_mirrored_right_hand():
    """side='left' estimates in the mirrored image: on a mirrored frame it gives the mirrored joints."""
    from dataclasses import replace

    from handfusion.sensors.depth.synth import SceneConfig, frame_rng, synth_frame

    est = DepthPoseEstimator.default()
    frame = synth_frame(frame_rng(4242, 0), SceneConfig.test())
    right = est.estimate(frame.depth, frame.intrinsics)
    intr = frame.intrinsics
    mirrored = replace(intr, cx=intr.width - 1 - intr.cx)
    left = est.estimate(frame.depth[:, ::-1], mirrored, side="left")
    assert right.hand_found and left.hand_found
    np.testing.assert_allclose(left.joints, right.joints * [-1.0, 1.0, 1.0], atol=1e-3)
    np.testing.assert_allclose(left.confidence, right.confidence, atol=1e-6)


@pytest.mark.slow
def test_left_hand_session_is_tracked(tmp_path):
    from handfusion.sim.session import SessionConfig, simulate_session

    path = simulate_session(SessionConfig(duration_s=3.0, side="left", scenario=None, seed=3, user=4), tmp_path / "left.mcap")
    rec = read_recording(path)
    seq = DepthPoseEstimator.default().estimate_recording(rec)
    err = np.linalg.norm(seq.joints - rec["truth/depth"]["joints"], axis=-1)
    visible = rec["truth/depth"]["visibility"].all(axis=1) & seq.hand_found
    assert seq.hand_found.mean() > 0.8 and np.nanmean(err[visible]) < 25.0


def test_in_view_weights_ramp_to_zero_at_the_border_and_scale_a_cut_hand():
    from handfusion.sensors.depth.estimator import BORDER_MARGIN, in_view_weights

    intr = CameraIntrinsics(320, 240, 300.0, 300.0, 160.0, 120.0)
    rng = np.random.default_rng(5)
    joints = np.column_stack([rng.uniform(-60, 60, 21), rng.uniform(-50, 50, 21), rng.uniform(450, 550, 21)])
    np.testing.assert_array_equal(in_view_weights(joints, intr), np.ones(21))  # well inside (|u - cx| < 40 px)
    moved = joints.copy()
    margin_px = BORDER_MARGIN * intr.width
    z = moved[:2, 2]
    moved[0, 0] = (-0.5 - 5.0 - intr.cx) * z[0] / intr.fx  # 5 px beyond the left border
    moved[1, 0] = (-0.5 + margin_px / 2 - intr.cx) * z[1] / intr.fx  # half-way into the margin
    w = in_view_weights(moved, intr)
    share = (0.0 + 0.5 + 19.0) / 21.0
    np.testing.assert_allclose(w, np.r_[0.0, 0.5, np.ones(19)] * share, atol=1e-9)
    behind = joints.copy()
    behind[3, 2] = -10.0
    assert in_view_weights(behind, intr)[3] == 0.0
    batch = np.stack([joints, moved])  # batch-first
    np.testing.assert_allclose(in_view_weights(batch, intr), np.stack([np.ones(21), w]))


def test_a_hand_cut_by_the_image_border_loses_its_confidence(estimator, test_frames):
    fr = test_frames[0]
    whole = estimator.estimate(fr.depth, fr.intrinsics)
    assert whole.hand_found
    # The same scene with the image's left edge moved to the middle of the hand: the same rays,
    # k pixels fewer on the left (cx - k), so the hand's left part is outside the image.
    uv = fr.intrinsics.project(fr.joints)
    k = int(np.round(np.median(uv[:, 0])))
    intr = CameraIntrinsics(
        fr.intrinsics.width - k,
        fr.intrinsics.height,
        fr.intrinsics.fx,
        fr.intrinsics.fy,
        fr.intrinsics.cx - k,
        fr.intrinsics.cy,
        fr.intrinsics.depth_unit_mm,
    )
    cut = estimator.estimate(np.ascontiguousarray(fr.depth[:, k:]), intr)
    assert (fr.intrinsics.project(fr.joints)[:, 0] < k).sum() >= 5  # the truth: a good part of the hand is gone
    assert cut.hand_found  # the network still places a hand (30 mm off on this frame) ...
    outside = intr.project(cut.joints)[:, 0] < -0.5
    assert outside.sum() >= 2 and np.all(cut.confidence[outside] == 0.0)  # ... but not with confidence
    assert cut.confidence.mean() < 0.5 * whole.confidence.mean()
