"""Tracking needs no training framework: the commands a user runs to track, estimate, evaluate,
replay and stream never import torch (they run the depth network on ONNX Runtime, loaded from
its runtime file), and the training commands say in one line how to get it when it is missing."""

from __future__ import annotations

import socket
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from handfusion.sensors.depth.estimator import DEFAULT_WEIGHTS, DepthPoseEstimator
from handfusion.sensors.depth.runtime import read_runtime_file, runtime_path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: Runs each command in one process and reports the modules of torch it loaded.
_COMMANDS = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from handfusion.cli import main

    tmp, port = Path(sys.argv[1]), sys.argv[2]
    session = str(tmp / "s.mcap")
    runs = {
        "simulate": ["simulate", "-o", session, "--duration", "3", "--seed", "3", "--quiet"],
        "estimate-depth": ["estimate-depth", session, "-o", str(tmp / "poses.npz")],
        "evaluate": ["evaluate", session, "--json", str(tmp / "e.json"), "--no-depth-cache"],
        "replay": ["replay", session, "--csv", str(tmp / "r.csv"), "--bvh", str(tmp / "r.bvh"), "--osc", port, "--quiet"],
        "track": ["track", session, "--csv", str(tmp / "t.csv"), "--websocket", port, "--quiet"],
    }
    for name, argv in runs.items():
        code = main(argv)
        print(f"{name} exit {code} torch loaded: {'torch' in sys.modules}", flush=True)
    """
)


@pytest.mark.slow
def test_tracking_estimating_evaluating_and_streaming_never_import_torch(tmp_path):
    run = subprocess.run(
        [sys.executable, "-c", _COMMANDS, str(tmp_path), str(_free_port())], capture_output=True, text=True, timeout=600
    )
    lines = [line for line in run.stdout.splitlines() if " exit " in line]
    assert run.returncode == 0, run.stderr[-2000:]
    assert [line.split()[0] for line in lines] == ["simulate", "estimate-depth", "evaluate", "replay", "track"], run.stdout
    for line in lines:
        assert line.endswith("exit 0 torch loaded: False"), line
    assert (tmp_path / "t.csv").stat().st_size > 0 and (tmp_path / "r.bvh").stat().st_size > 0


def test_the_runtime_file_is_the_weights_file_without_torch():
    pytest.importorskip("torch")
    from handfusion.sensors.depth.estimator import read_weights
    from handfusion.sensors.depth.network import weights_fingerprint

    weights, runtime = read_weights(DEFAULT_WEIGHTS), read_runtime_file(runtime_path(DEFAULT_WEIGHTS))
    assert runtime["fingerprint"] == weights_fingerprint(weights["state_dict"])  # written from these weights
    for key in ("net", "crop", "offset_radius_mm", "calibration", "training"):
        assert runtime[key] == weights[key], key
    for key in ("mean", "std"):
        np.testing.assert_array_equal(runtime["refiner"][key], weights["refiner"][key].numpy())
    for a, b in zip(
        runtime["refiner"]["weights"] + runtime["refiner"]["biases"], weights["refiner"]["weights"] + weights["refiner"]["biases"]
    ):
        np.testing.assert_array_equal(a, b.numpy())


def test_the_estimator_from_the_runtime_file_estimates_what_the_weights_file_does():
    pytest.importorskip("torch")
    from handfusion.sensors.depth.synth import SceneConfig, frame_rng, synth_frame

    light, full = DepthPoseEstimator.load(runtime_path(DEFAULT_WEIGHTS)), DepthPoseEstimator.load(DEFAULT_WEIGHTS)
    assert light.model is None and light.backend == full.backend == "onnxruntime"
    for i in range(3):
        frame = synth_frame(frame_rng(99, i), SceneConfig.calibration())
        a, b = light.estimate(frame.depth, frame.intrinsics), full.estimate(frame.depth, frame.intrinsics)
        assert a.hand_found == b.hand_found
        np.testing.assert_array_equal(a.joints, b.joints)
        np.testing.assert_array_equal(a.confidence, b.confidence)


def test_a_runtime_file_without_its_onnx_export_or_from_other_weights_is_refused(tmp_path):
    runtime = tmp_path / "m.npz"
    runtime.write_bytes(runtime_path(DEFAULT_WEIGHTS).read_bytes())
    with pytest.raises(ValueError, match="m.npz: its network cannot run"):
        DepthPoseEstimator.load(runtime)
    (tmp_path / "m.onnx").write_bytes(DEFAULT_WEIGHTS.with_suffix(".onnx").read_bytes())
    assert DepthPoseEstimator.load(tmp_path / "m.onnx").backend == "onnxruntime"
    from handfusion.sensors.depth.runtime import write_runtime_file

    write_runtime_file(read_runtime_file(runtime), "0" * 64, runtime)  # stamped for other weights
    with pytest.raises(ValueError, match="exported from other weights"):
        DepthPoseEstimator.load(runtime)
    runtime.write_bytes(b"not a model")
    with pytest.raises(ValueError, match="m.npz: not a readable depth model runtime file"):
        DepthPoseEstimator.load(runtime)


_WITHOUT_TORCH = textwrap.dedent(
    """
    import sys
    sys.modules["torch"] = None  # as if it were not installed: importing it raises ModuleNotFoundError
    from handfusion.cli import main
    sys.exit(main(sys.argv[1:]))
    """
)


@pytest.mark.parametrize(
    "command",
    # One command in the fast set; the others (each a subprocess) with the slow ones.
    [
        ["train-depth", "--steps", "1"],
        pytest.param(["calibrate-depth"], marks=pytest.mark.slow),
        pytest.param(["export-depth"], marks=pytest.mark.slow),
        pytest.param(["evaluate-depth", "--weights", "w.pt"], marks=pytest.mark.slow),
    ],
)
def test_without_torch_the_training_commands_say_how_to_get_it(tmp_path, command):
    run = subprocess.run(
        [sys.executable, "-c", _WITHOUT_TORCH, *command], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "handfusion[train]" in lines[0] and lines[0].startswith(f"handfusion {command[0]}: error:"), (
        run.stderr
    )
