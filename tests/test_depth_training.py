"""train-depth: a killed run resumed from its checkpoint ends where the uninterrupted run does; the
command's network shape options."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from handfusion.cli import main
from handfusion.sensors.depth import training
from handfusion.sensors.depth.runtime import NetConfig
from handfusion.sensors.depth.training import TrainConfig, train

#: A network and run small enough for a test; a checkpoint after every step.
TINY = TrainConfig(
    steps=6, budget_minutes=1000.0, batch=2, warmup_steps=2, checkpoint_minutes=0.0, net=NetConfig(stem=8, width=8, levels=(8,))
)


def _run(workdir, weights, resume=False, log=None):
    return train(
        TINY,
        workdir,
        weights,
        resume=resume,
        progress=False,
        calibrate_frames=0,
        log=log or (lambda _: None),
        workers=0,
        threads=1,
        refiner_frames=0,
    )


def _state(path) -> dict:
    return torch.load(path, weights_only=True)["state_dict"]


@pytest.mark.slow
def test_a_killed_run_resumed_from_its_checkpoint_ends_where_the_uninterrupted_run_does(tmp_path, monkeypatch):
    _run(tmp_path / "straight", tmp_path / "straight.pt")

    generate = training.GeneratedBatches.__getitem__

    def killed_at_step_4(self, step):
        if step == 4:
            raise KeyboardInterrupt  # the process dies while step 4's frames are made
        return generate(self, step)

    monkeypatch.setattr(training.GeneratedBatches, "__getitem__", killed_at_step_4)
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path / "killed", tmp_path / "killed.pt")
    assert not (tmp_path / "killed.pt").exists()
    monkeypatch.setattr(training.GeneratedBatches, "__getitem__", generate)
    lines = []
    _run(tmp_path / "killed", tmp_path / "killed.pt", resume=True, log=lines.append)
    assert any(line.startswith("resumed at step 4") for line in lines)
    assert torch.load(tmp_path / "killed.pt", weights_only=True)["training"]["steps"] == TINY.steps
    straight, resumed = _state(tmp_path / "straight.pt"), _state(tmp_path / "killed.pt")
    assert straight.keys() == resumed.keys()
    for name in straight:  # the same frames, order and schedule (the first steps' rate moves by 1e-10 with the clock)
        torch.testing.assert_close(resumed[name], straight[name], rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_a_network_with_narrow_strided_shortcuts_trains_them_in_the_plain_layout(tmp_path):
    thin = dataclasses.replace(TINY, steps=2, net=NetConfig(stem=4, width=8, levels=(8,)))  # 4 and 8 channels: see cpu_layout
    lines = []
    train(
        thin,
        tmp_path,
        tmp_path / "w.pt",
        progress=False,
        calibrate_frames=0,
        log=lines.append,
        workers=0,
        threads=1,
        refiner_frames=0,
    )
    assert torch.load(tmp_path / "w.pt", weights_only=True)["training"]["steps"] == 2
    layout = next(line for line in lines if line.startswith("layout:"))
    assert "stem.1.skip.0" in layout  # 4 input channels: under the channel block of every CPU


@pytest.mark.slow
def test_train_depth_trains_the_network_shape_it_is_given(tmp_path):
    out = tmp_path / "w.pt"
    code = main(
        [
            "train-depth",
            "-o",
            str(out),
            "--workdir",
            str(tmp_path / "run"),
            "--steps",
            "2",
            "--batch",
            "2",
            "--stacks",
            "2",
            "--width",
            "8",
            "--levels",
            "8,8",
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
    )
    assert code == 0
    net = torch.load(out, weights_only=True)["net"]
    assert (net["stacks"], net["width"], net["levels"]) == (2, 8, [8, 8])
    with pytest.raises(SystemExit) as exit_info:
        main(["train-depth", "--levels", "64,zero", "--workdir", str(tmp_path / "bad")])
    assert exit_info.value.code == 2


def test_the_commands_defaults_are_the_training_defaults():
    """The CLI spells its defaults out (it must not import torch to parse arguments): they are the
    library's, the recipe that trains within 2 hours on 2 cores."""
    from handfusion.cli import build_parser
    from handfusion.sensors.depth.refine import DEFAULT_FRAMES

    parser = build_parser()
    train_args = parser.parse_args(["train-depth"])
    assert train_args.minutes == TrainConfig().budget_minutes
    assert train_args.refiner_frames == DEFAULT_FRAMES


@pytest.mark.slow
def test_calibrate_depth_fits_a_refiner_and_keeps_the_network(tmp_path):
    from handfusion.sensors.depth.estimator import DEFAULT_WEIGHTS, DepthPoseEstimator

    weights = tmp_path / "w.pt"
    weights.write_bytes(DEFAULT_WEIGHTS.read_bytes())
    weights.with_suffix(".onnx").write_bytes(DEFAULT_WEIGHTS.with_suffix(".onnx").read_bytes())
    before = _state(weights)
    code = main(
        [
            "calibrate-depth",
            "--weights",
            str(weights),
            "--refiner-frames",
            "60",
            "--calibrate-frames",
            "20",
            "--workers",
            "1",
            "--quiet",
        ]
    )
    assert code == 0
    payload = torch.load(weights, weights_only=True)
    assert "fitted on" in payload["refiner"]["report"] and 10 <= payload["calibration"]["frames"] <= 20
    assert all(torch.equal(before[k], payload["state_dict"][k]) for k in before)
    est = DepthPoseEstimator.load(weights)
    assert est.refiner is not None and est.backend == "onnxruntime"  # the export still matches the weights

    assert main(["calibrate-depth", "--weights", str(tmp_path / "none.pt"), "--quiet"]) == 2
    (tmp_path / "junk.pt").write_text("not weights")
    assert main(["calibrate-depth", "--weights", str(tmp_path / "junk.pt"), "--quiet"]) == 2


@pytest.mark.slow
def test_calibrate_depth_refits_a_runtime_file_without_its_weights(tmp_path, capsys):
    """A model shipped as its runtime file and ONNX export alone (no ``.pt``) is refitted torch-free
    network and all: a new refiner and calibration, the same weights' fingerprint, the export still used."""
    from handfusion.sensors.depth.estimator import DEFAULT_WEIGHTS, DepthPoseEstimator
    from handfusion.sensors.depth.runtime import read_runtime_file, runtime_path

    runtime = tmp_path / "w.npz"
    runtime.write_bytes(runtime_path(DEFAULT_WEIGHTS).read_bytes())
    runtime.with_suffix(".onnx").write_bytes(DEFAULT_WEIGHTS.with_suffix(".onnx").read_bytes())
    before = read_runtime_file(runtime)
    args = ["calibrate-depth", "--weights", str(runtime), "--refiner-frames", "60", "--calibrate-frames", "20"]
    assert main(args + ["--workers", "1", "--quiet"]) == 0
    assert f"{runtime}: pose refiner and confidence rewritten" in capsys.readouterr().out
    after = read_runtime_file(runtime)
    assert not (tmp_path / "w.pt").exists()
    assert after["fingerprint"] == before["fingerprint"] and after["net"] == before["net"]
    assert after["refiner"]["report"] != before["refiner"]["report"] and "fitted on" in after["refiner"]["report"]
    assert 10 <= after["calibration"]["frames"] <= 20
    est = DepthPoseEstimator.load(runtime)
    assert est.refiner is not None and est.backend == "onnxruntime"
    keep = ["calibrate-depth", "--weights", str(runtime), "--refiner-frames", "0", "--calibrate-frames", "0", "--quiet"]
    assert main(keep) == 0
    assert "nothing to refit" in capsys.readouterr().out
    assert read_runtime_file(runtime)["calibration"] == after["calibration"]


# --------------------------------------------------------------------------- a model shipped without its .pt


@pytest.fixture(scope="module")
def exported_net(tmp_path_factory):
    """A small network with batch norms far from the identity, its ONNX export, and crops to run on."""
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    from handfusion.sensors.depth.network import DenseRegressionNet, export_onnx

    torch.manual_seed(3)
    net = DenseRegressionNet(NetConfig(stem=8, width=16, levels=(16, 24)))
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.3, 3.0)
                m.weight.uniform_(0.5, 2.0)
                m.bias.uniform_(-0.3, 0.3)
    net.eval()
    path = export_onnx(net, tmp_path_factory.mktemp("onnx") / "net.onnx")
    images = torch.rand(6, 1, 128, 128)
    return net, path, images


@pytest.mark.slow
def test_a_network_rebuilt_from_its_export_computes_its_maps(exported_net):
    from handfusion.sensors.depth.network import model_from_onnx

    net, path, images = exported_net
    rebuilt = model_from_onnx(path, net.config, images)
    with torch.no_grad():
        expected = net(images)[-1]
        torch.testing.assert_close(rebuilt.eval()(images)[-1], expected, rtol=0, atol=1e-4)
        # Its batch norms hold the statistics of their inputs on these crops: normalised by the batch's
        # own statistics (training mode), the same crops give the same maps.
        torch.testing.assert_close(rebuilt.train()(images)[-1], expected, rtol=0, atol=1e-3)
    other = NetConfig(stem=8, width=16, levels=(16, 32))
    with pytest.raises(ValueError, match=r"net\.onnx: not an export of a .*levels=\(16, 32\)"):
        model_from_onnx(path, other, images)
    garbage = path.with_name("garbage.onnx")
    garbage.write_bytes(b"not a network")
    with pytest.raises(ValueError, match="garbage.onnx: not an ONNX file"):
        model_from_onnx(garbage, net.config, images)


@pytest.mark.slow
def test_train_depth_fine_tunes_a_runtime_file_from_its_export(tmp_path, capsys):
    """``--init`` a model shipped as its runtime file and ONNX export alone (no ``.pt``): at a
    vanishing learning rate the fine-tune computes the starting network's maps (to the batch norms'
    running statistics, which two training steps move a little)."""
    from handfusion.sensors.depth.estimator import read_weights
    from handfusion.sensors.depth.network import DenseRegressionNet

    args = ["train-depth", "--batch", "2", "--width", "8", "--levels", "8", "--calibrate-frames", "0"]
    args += ["--refiner-frames", "0", "--workers", "0", "--threads", "1", "--quiet", "--steps", "2"]
    first = tmp_path / "first.pt"
    assert main(args + ["-o", str(first), "--workdir", str(tmp_path / "a"), "--seed", "1"]) == 0
    runtime = tmp_path / "shipped.npz"
    runtime.write_bytes(first.with_suffix(".npz").read_bytes())
    tuned = tmp_path / "tuned.pt"
    base = args + ["-o", str(tuned), "--workdir", str(tmp_path / "b"), "--lr", "1e-12"]
    assert main(base + ["--init", str(runtime)]) == 2  # no export beside it: one line naming it
    assert "shipped.onnx" in capsys.readouterr().err.strip().splitlines()[-1]
    runtime.with_suffix(".onnx").write_bytes(first.with_suffix(".onnx").read_bytes())
    assert main(base + ["--init", str(runtime)]) == 0
    config = NetConfig(stem=16, width=8, levels=(8,))
    nets = []
    for path in (first, tuned):
        net = DenseRegressionNet(config)
        net.load_state_dict(read_weights(path)["state_dict"])
        nets.append(net.eval())
    images = training.GeneratedBatches(TrainConfig(batch=4, seed=5, net=config), training.SceneConfig())[0]["image"]
    with torch.no_grad():
        start, fine_tuned = (net(images)[-1] for net in nets)
    scale = float(start.abs().max())
    assert float((fine_tuned - start).abs().max()) < 0.01 * scale
    fresh = tmp_path / "fresh.pt"  # the same run without --init starts from random weights
    assert main(args + ["-o", str(fresh), "--workdir", str(tmp_path / "c"), "--lr", "1e-12"]) == 0
    nets[1].load_state_dict(read_weights(fresh)["state_dict"])
    with torch.no_grad():
        assert float((nets[1](images)[-1] - start).abs().max()) > 0.1 * scale
    # The fine-tune's file says what it started from, and the report reads the whole chain.
    from handfusion.eval.depth_benchmark import training_line

    record = read_weights(tuned)["training"]
    assert record["started_from"] == {"weights": "shipped.npz", "training": read_weights(first)["training"]}
    assert "started_from" not in read_weights(fresh)["training"]
    line = training_line(record)
    assert line.startswith("2 steps, 4 frames") and ", started from shipped.npz (2 steps, 4 frames" in line
