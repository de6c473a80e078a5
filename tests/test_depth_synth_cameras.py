"""Synthetic depth frames with randomised real cameras, real backgrounds, and the default frames unchanged."""

from __future__ import annotations

import dataclasses
import hashlib
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch

from handfusion.camera import CAMERA_MODELS
from handfusion.cli import main
from handfusion.sensors.depth.crop import CropConfig
from handfusion.sensors.depth.network import DenseRegressionNet
from handfusion.sensors.depth.runtime import NetConfig
from handfusion.sensors.depth.synth import (
    DISTANCE_MM,
    RESOLUTIONS,
    SceneConfig,
    background_files,
    frame_rng,
    load_background,
    random_camera,
    synth_frame,
)
from handfusion.sensors.depth.training import GeneratedBatches, TrainConfig, dense_loss, training_sample
from handfusion.sim import depth as D


def _digest(*arrays) -> str:
    m = hashlib.sha256()
    for a in arrays:
        m.update(np.ascontiguousarray(a).tobytes())
    return m.hexdigest()[:16]


# Recorded with the generator as it was before randomised cameras existed (commit 71393b9): the
# default training and test frames, and the training crops, must stay these bits, so the shipped
# model's recipe still reproduces.
DEFAULT_TRAIN = ["91b27f16de1a8175", "98f6c414d54960f4", "45029c32fa756173", "95b3d4ca397b664d"]
DEFAULT_TEST = ["cffc622b1c96a236", "5351b2f70d9077a2", "c9f132b2855fb2e2", "4f109a5ed607808d"]
DEFAULT_SAMPLES = ["e960966b7a94a0ed", "17710c9354bc851c", "a728e9b99f4dc68f", "242b62b070a4ff9f"]


def test_the_default_frames_are_bit_identical_to_before():
    train = [synth_frame(frame_rng(0, i), SceneConfig()) for i in range(4)]
    assert [_digest(f.depth, f.joints, f.visibility) for f in train] == DEFAULT_TRAIN
    test = [synth_frame(frame_rng(12345, i), SceneConfig.test()) for i in range(4)]
    assert [_digest(f.depth, f.joints, f.visibility) for f in test] == DEFAULT_TEST
    samples = [training_sample(frame_rng(0, i), SceneConfig(), CropConfig()) for i in range(4)]
    assert [_digest(s[0].image, s[0].points, s[1], s[2]) for s in samples] == DEFAULT_SAMPLES
    assert TrainConfig().scene() == SceneConfig()


def test_random_cameras_cover_every_family_model_and_resolution():
    cams = [random_camera(np.random.default_rng([3, i])) for i in range(400)]
    assert Counter(c.family for c in cams).keys() == {"structured_light", "active_stereo", "time_of_flight"}
    assert {c.model for c in cams} == set(CAMERA_MODELS)
    sizes = {(c.intrinsics.width, c.intrinsics.height) for c in cams}
    assert sizes == set(RESOLUTIONS)
    assert min(w for w, _ in sizes) == 320 and max(w for w, _ in sizes) == 1280
    assert min(h for _, h in sizes) == 240 and max(h for _, h in sizes) == 720
    noise_of = {
        "structured_light": D.StructuredLightNoise,
        "active_stereo": D.ActiveStereoNoise,
        "time_of_flight": D.TimeOfFlightNoise,
    }
    for c in cams:
        model = CAMERA_MODELS[c.model]
        assert model.family == c.family and isinstance(c.noise, noise_of[c.family])
        nominal = 2 * np.arctan(0.5 * model.intrinsics.width / model.intrinsics.fx)
        fov = 2 * np.arctan(0.5 * c.intrinsics.width / c.intrinsics.fx)
        assert abs(fov / nominal - 1.0) <= 0.061
        assert c.intrinsics.depth_unit_mm == model.depth_unit_mm


def test_random_frames_cover_the_distances_views_and_held_objects():
    scene = SceneConfig(cameras="random")
    frames = [training_sample(frame_rng(5, i), scene, CropConfig())[3] for i in range(120)]
    z = np.array([f.palm[2] for f in frames])
    assert z.min() >= DISTANCE_MM[0] - 1 and z.max() <= DISTANCE_MM[1] + 1
    assert z.min() < 300.0 and z.max() > 1500.0
    views = Counter(f.view for f in frames)
    assert 0.35 < views["egocentric"] / len(frames) < 0.65 and views["third_person"] > 0.3 * len(frames)
    held = Counter(f.held for f in frames)
    assert {"cylinder", "box", "sphere"} <= held.keys()
    assert 0.25 < 1 - held[""] / len(frames) < 0.55
    # Egocentric hands are near (a head-mounted camera), third-person ones reach far.
    ego = np.array([f.view == "egocentric" for f in frames])
    assert z[ego].max() <= 650.0 + 1 and z[~ego].max() > 1200.0
    for f in frames:  # each frame's window of its camera, in that camera's depth unit
        assert f.depth.shape == f.intrinsics.shape and f.depth.dtype == np.uint16
        assert f.intrinsics.depth_unit_mm == CAMERA_MODELS[f.camera].depth_unit_mm


def test_the_held_out_random_set_keeps_the_whole_hand_in_view_on_unseen_users():
    for i in range(6):
        f = synth_frame(frame_rng(12345, i), SceneConfig.test_random())
        assert 0 <= f.user < 20
        uv = f.intrinsics.project(f.joints)
        assert (uv >= 0).all() and (uv[:, 0] < f.intrinsics.width).all() and (uv[:, 1] < f.intrinsics.height).all()
        # The sensor sees the hand: valid depth at most joints' pixels, near the joints' depth.
        u, v = np.rint(uv).astype(int).T
        mm = f.depth[v, u] * f.intrinsics.depth_unit_mm
        assert np.mean((mm > 0) & (np.abs(mm - f.joints[:, 2]) < 60.0)) > 0.3


@pytest.mark.slow
def test_twenty_training_steps_on_random_cameras_lower_the_loss():
    """The smoke test of the randomised-data recipe (docs/training.md): seeded, a small network, CPU."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as training runs; more threads only contend on a shared host
    try:
        _twenty_steps()
    finally:
        torch.set_num_threads(threads)


def _twenty_steps():
    torch.manual_seed(0)
    config = TrainConfig(batch=8, seed=0, cameras="random", net=NetConfig(stem=8, width=16, levels=(16, 16)))
    data = GeneratedBatches(config, config.scene())
    model = DenseRegressionNet(config.net)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    probe = data[1000]  # frames not trained on

    def probe_loss():
        with torch.no_grad():
            return float(dense_loss(model(probe["image"]), probe, config.offset_radius_mm, config.heatmap_radius_px))

    before = probe_loss()
    for step in range(20):
        batch = data[step]
        loss = dense_loss(model(batch["image"]), batch, config.offset_radius_mm, config.heatmap_radius_px)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert probe_loss() < 0.8 * before


# --------------------------------------------------------------------------- real backgrounds


def _write_png(path, depth_mm, unit=0.125):
    from PIL import Image

    Image.fromarray(np.rint(np.asarray(depth_mm) / unit).astype(np.uint16)).save(path)


@pytest.fixture()
def background_dir(tmp_path):
    """Three synthetic 'real' frames: a slanted wall at 700-1000 mm with a hand-like blob at 450 mm."""
    folder = tmp_path / "bg"
    (folder / "seq").mkdir(parents=True)
    v, u = np.indices((240, 320))
    for k in range(3):
        z = 700.0 + 300.0 * u / 320 + 20 * k
        z[(u - 100 - 40 * k) ** 2 + (v - 120) ** 2 < 30**2] = 450.0
        z[:10] = 0.0
        _write_png(folder / "seq" / f"{k}.png", z)
    return folder


def test_a_background_loses_its_hand_and_keeps_the_rest(background_dir):
    files = background_files(background_dir)
    assert len(files) == 3
    bg = load_background(files[0])
    assert bg.shape == (240, 320)
    assert not ((bg > 0) & (bg < 600)).any()  # the blob (and its rim) cleared
    assert (bg[100:140, 250:300] > 0).all()  # the wall far from it kept
    (background_dir / "empty").mkdir()
    with pytest.raises(ValueError, match="no .png"):
        background_files(background_dir / "empty")
    (background_dir / "bad.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="bad.png"):
        load_background(background_dir / "bad.png")


def test_backgrounds_are_composited_behind_the_simulated_hand(background_dir):
    files = background_files(background_dir)
    plain = SceneConfig(occluders=False, distractors=False, whole_hand_in_view=True)
    with_bg = SceneConfig(occluders=False, distractors=False, whole_hand_in_view=True, backgrounds=files, background_share=1.0)
    for i in range(4):
        a, b = synth_frame(frame_rng(9, i), plain), synth_frame(frame_rng(9, i), with_bg)
        np.testing.assert_array_equal(a.joints, b.joints)  # the same hand
        mm_a, mm_b = (f.depth * f.intrinsics.depth_unit_mm for f in (a, b))
        assert (mm_b > 0).mean() > (mm_a > 0).mean() + 0.3
        # Away from everything the plain frame sees (hand, forearm, their holes), the background
        # lies behind the hand: at least 100 mm behind its farthest joint, as composited.
        from scipy import ndimage

        added = (mm_b > 0) & ~ndimage.binary_dilation(mm_a > 0, iterations=6)
        assert added.mean() > 0.3
        assert (mm_b[added] > a.joints[:, 2].max() + 90.0).all()


@pytest.mark.slow
def test_train_depth_takes_backgrounds_and_refuses_a_bad_folder(tmp_path, background_dir, capsys):
    out = tmp_path / "w.pt"
    args = [
        "train-depth",
        "-o",
        str(out),
        "--workdir",
        str(tmp_path / "run"),
        "--steps",
        "2",
        "--batch",
        "2",
        "--width",
        "8",
        "--levels",
        "8",
        "--calibrate-frames",
        "0",
        "--refiner-frames",
        "0",
        "--workers",
        "0",
        "--threads",
        "1",
        "--quiet",
    ]
    assert main(args + ["--cameras", "random", "--backgrounds", str(background_dir)]) == 0
    config = torch.load(out, weights_only=True)["training"]["config"]
    assert '"cameras": "random"' in config and str(background_dir) in config
    assert main(args + ["--backgrounds", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("handfusion train-depth: error:") and "nowhere" in err[-1]


def test_eval_depth_runs_the_random_set_and_breaks_it_down(capsys):
    assert main(["eval-depth", "--cameras", "random", "--frames", "4"]) == 0
    out = capsys.readouterr().out
    assert "held-out test: 4 frames" in out and "randomised cameras" in out
    rows = [line.split()[0] for line in out.splitlines() if line.split()[:1] in (["camera"], ["view"], ["held"], ["palm"])]
    assert {"camera", "view", "held", "palm"} <= set(rows)
    with pytest.raises(SystemExit) as exit_info:
        main(["eval-depth", "--cameras", "kinect"])
    assert exit_info.value.code == 2


def test_the_refiner_and_the_confidence_are_fitted_on_the_training_cameras(monkeypatch):
    from handfusion.sensors.depth import confidence_fit, refine_fit
    from handfusion.sensors.depth.estimator import DEFAULT_WEIGHTS, DepthPoseEstimator

    refine_fit._worker_init(str(DEFAULT_WEIGHTS))
    _, _, truth = refine_fit._examples(4711, [3], "random")
    np.testing.assert_array_equal(truth[0], synth_frame(frame_rng(4711, 3), SceneConfig(cameras="random")).joints)
    _, _, truth = refine_fit._examples(4711, [3])
    np.testing.assert_array_equal(truth[0], synth_frame(frame_rng(4711, 3), SceneConfig()).joints)

    seen = []

    class Seen(Exception):
        pass

    def recording(rng, scene, *args, **kwargs):
        seen.append(scene)
        raise Seen

    monkeypatch.setattr(confidence_fit, "synth_frame", recording)
    for cameras in ("random", "sr305"):
        with pytest.raises(Seen):
            confidence_fit.calibrate_confidence(DepthPoseEstimator.load(DEFAULT_WEIGHTS), 20, cameras=cameras, negative_share=0.0)
    assert seen[0] == dataclasses.replace(SceneConfig.calibration(), cameras="random")
    assert seen[1] == SceneConfig.calibration()


# --------------------------------------------------------------------------- fine-tunes: mixed cameras, --init


def test_mixed_cameras_draw_each_frame_from_one_of_the_two_sets():
    kinds = []
    for i in range(40):
        frame = synth_frame(frame_rng(3, i), SceneConfig(cameras="mixed"))
        rng = frame_rng(3, i)
        chosen = "random" if rng.random() < 0.5 else "sr305"  # the frame's one extra draw
        expected = synth_frame(rng, SceneConfig(cameras=chosen))
        np.testing.assert_array_equal(frame.depth, expected.depth)
        np.testing.assert_array_equal(frame.joints, expected.joints)
        assert (frame.camera != "") == (chosen == "random")  # randomised frames name their camera model
        kinds.append(chosen)
    assert 10 <= kinds.count("random") <= 30
    assert all(
        f.camera == "" for f in (synth_frame(frame_rng(3, i), SceneConfig(cameras="mixed", random_share=0.0)) for i in range(4))
    )
    with pytest.raises(ValueError, match="random_share"):
        SceneConfig(cameras="mixed", random_share=1.5)


@pytest.mark.slow
def test_train_depth_fine_tunes_from_init_weights_on_mixed_cameras(tmp_path, capsys):
    args = ["train-depth", "--batch", "2", "--width", "8", "--levels", "8", "--calibrate-frames", "0"]
    args += ["--refiner-frames", "0", "--workers", "0", "--threads", "1", "--quiet"]
    first = tmp_path / "first.pt"
    assert main(args + ["-o", str(first), "--workdir", str(tmp_path / "a"), "--steps", "3", "--seed", "1"]) == 0
    start = torch.load(first, weights_only=True)["state_dict"]
    names = [n for n, _ in DenseRegressionNet(NetConfig(stem=16, width=8, levels=(8,))).named_parameters()]

    def trained(name, *more):
        out = tmp_path / f"{name}.pt"
        assert main(args + ["-o", str(out), "--workdir", str(tmp_path / name), "--steps", "1", *more]) == 0
        return torch.load(out, weights_only=True)

    # A vanishing learning rate: the fine-tune's weights are its starting file's; a run from
    # scratch (seed 0's initial weights, the file's were seed 1's) is far from them.
    tuned = trained("tuned", "--init", str(first), "--cameras", "mixed", "--lr", "1e-12")
    fresh = trained("fresh", "--lr", "1e-12")
    for n in names:
        torch.testing.assert_close(tuned["state_dict"][n], start[n], rtol=0, atol=1e-9)
    assert max(float((fresh["state_dict"][n] - start[n]).abs().max()) for n in names) > 1e-4
    config = tuned["training"]["config"]
    assert '"cameras": "mixed"' in config and str(first) in config
    # Another network shape, or a file that is no weights file: one line, exit 2.
    capsys.readouterr()
    refused = args + ["-o", str(tmp_path / "x.pt"), "--workdir", str(tmp_path / "x"), "--steps", "1"]
    assert main(refused + ["--width", "16", "--init", str(first)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("handfusion train-depth: error:") and "first.pt" in err[-1] and "network" in err[-1]
    assert main(refused + ["--init", str(tmp_path / "none.pt")]) == 2
    assert "none.pt" in capsys.readouterr().err.strip().splitlines()[-1]


def test_the_shipped_mixed_cameras_model_finds_more_hands_on_the_random_set_than_the_default():
    from handfusion.eval.depth_benchmark import run_eval
    from handfusion.sensors.depth.estimator import DepthPoseEstimator
    from handfusion.sensors.depth.runtime import SHIPPED_MODELS, weights_file

    assert weights_file("mixed-cameras") == SHIPPED_MODELS["mixed-cameras"]
    assert weights_file("some/file.pt") == Path("some/file.pt")
    mixed = DepthPoseEstimator.load(weights_file("mixed-cameras"))
    default = run_eval(DepthPoseEstimator.default(), n_frames=40, seed=777, cameras="random")
    tuned = run_eval(mixed, n_frames=40, seed=777, cameras="random")
    assert tuned.found.sum() >= default.found.sum() + 5
    # Where both find the hand, the tuned model is not worse on the joints.
    both = tuned.found & default.found
    assert np.median(tuned.errors[both]) <= np.median(default.errors[both]) + 2.0


def test_weights_takes_a_shipped_models_name_on_the_command_line(capsys):
    assert main(["eval-depth", "--frames", "2", "--weights", "mixed-cameras"]) == 0
    assert "held-out test: 2 frames" in capsys.readouterr().out


def test_the_depth_report_gives_the_found_share_of_the_frames_with_the_hand_visible_apart():
    from handfusion import conventions as cv
    from handfusion.eval.depth_benchmark import EvalResult, format_report, visible_hand

    n, j = 10, cv.N_HD_JOINTS
    visibility = np.ones((n, j), bool)
    visibility[:4, : j - 10] = False  # 11 of 21 hidden: under half visible in the first 4 frames
    visibility[4, :10] = False  # 10 of 21 hidden: 11 visible, still counts as seen
    found = np.array([True, False, False, False] + [True] * 5 + [False])
    spread = np.arange(n * j, dtype=float).reshape(n, j) / (n * j)  # errors and confidences not constant
    errors = np.where(found[:, None], 5.0 + spread, np.inf)
    result = EvalResult(errors, np.where(found[:, None], 1.0 - spread, 0.0), visibility, found, np.ones(n))
    assert visible_hand(visibility).tolist() == [False] * 4 + [True] * 6
    text = format_report(result)
    assert "hand found in 6 (60.0%)" in text
    # 5 of the 6 frames with the hand visible; 1 of the 4 without.
    assert "in 6 frames: found in 5 (83.3%); in the other 4: 25.0%" in text
    every = format_report(EvalResult(errors, result.confidence, np.ones((n, j), bool), found, np.ones(n)))
    assert "hand visible" not in every  # every hand visible: nothing to tell apart


def test_a_joint_counts_as_measured_only_where_the_sensor_returned_its_surface():
    from handfusion import conventions as cv
    from handfusion.camera import CameraIntrinsics
    from handfusion.eval.depth_benchmark import measured_joints

    intr = CameraIntrinsics.sr300_like(320, 240)
    n = cv.N_HD_JOINTS
    u = np.where(np.arange(n) < 11, np.linspace(30, 110, n), np.linspace(210, 290, n))  # 11 left, 10 right
    z = 505.0
    joints = np.stack([(u - intr.cx) / intr.fx * z, np.full(n, 0.0), np.full(n, z)], axis=1)
    visible = np.ones(n, bool)
    visible[3] = False

    def plane(z_mm):  # the left half of the image returns a plane at z_mm, the right half nothing
        counts = np.zeros(intr.shape, np.uint16)
        counts[:, :160] = round(z_mm / intr.depth_unit_mm)
        return counts

    left = np.arange(n) < 11
    assert measured_joints(plane(500.0), intr, joints, visible).tolist() == (left & visible).tolist()
    assert measured_joints(plane(470.0), intr, joints, visible).tolist() == (left & visible).tolist()  # skin 35 mm in front
    assert not measured_joints(plane(450.0), intr, joints, visible).any()  # 55 mm in front: something else
    assert not measured_joints(plane(540.0), intr, joints, visible).any()  # 35 mm behind: a surface behind the hand
    assert not measured_joints(np.zeros(intr.shape, np.uint16), intr, joints, visible).any()


def test_the_depth_report_tells_apart_the_hands_the_sensor_lost():
    from handfusion import conventions as cv
    from handfusion.eval.depth_benchmark import EvalResult, format_report

    n, j = 10, cv.N_HD_JOINTS
    visibility = np.ones((n, j), bool)
    visibility[:2] = False  # two frames without the hand in view
    measured = visibility.copy()
    measured[2:5, :12] = False  # three more in view whose depth the sensor lost
    found = np.array([False, False, False, True, False] + [True] * 4 + [False])
    spread = np.arange(n * j, dtype=float).reshape(n, j) / (n * j)
    errors = np.where(found[:, None], 5.0 + spread, np.inf)
    result = EvalResult(errors, np.where(found[:, None], 1.0 - spread, 0.0), visibility, found, np.ones(n), (), measured)
    text = format_report(result)
    assert "in 8 frames: found in 5 (62.5%)" in text  # visible
    assert "in 5 frames: found in 4 (80.0%); 3 of the frames with the hand visible lost it in the sensor (found in 1)" in text
    same = EvalResult(errors, result.confidence, visibility, found, np.ones(n), (), visibility)
    assert "hand measured" not in format_report(same)  # the sensor lost no hand: nothing more to tell
