"""The depth network's training layout on this CPU: no convolution reaches oneDNN's faulty 1x1
strided backward kernel (it corrupts the heap on AVX-512 with fewer than 16 input channels, on
AVX2 with fewer than 8), and the networks of every shape train and run.

The shapes that crashed are trained in a subprocess: a fault there fails one test with the shape
named instead of killing the test session."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest
import torch
from torch import nn

from handfusion.sensors.depth import cpu_layout
from handfusion.sensors.depth.cpu_layout import plain_layout_convolutions, training_layout
from handfusion.sensors.depth.network import DenseRegressionNet
from handfusion.sensors.depth.runtime import NetConfig


def _convs(*shapes) -> nn.ModuleDict:
    """Named convolutions ``(in, out, kernel, stride)``."""
    return nn.ModuleDict({f"c{i}": nn.Conv2d(c_in, c_out, k, s) for i, (c_in, c_out, k, s) in enumerate(shapes)})


@pytest.mark.parametrize("block", [8, 16])
def test_only_the_narrow_1x1_strided_convolutions_train_plain(block):
    shapes = [(c_in, 32, 1, 2) for c_in in range(1, 2 * block + 1)]  # c0.. : 1 .. 2*block input channels
    shapes += [(4, 32, 3, 2), (4, 32, 7, 2), (4, 32, 1, 1), (4, 32, 1, 3)]
    model = _convs(*shapes)
    expected = {f"c{c_in - 1}" for c_in in range(2, block)} | {f"c{len(shapes) - 1}"}  # 2 .. block-1 channels; stride 3
    assert set(plain_layout_convolutions(model, block)) == expected


def test_the_block_follows_the_cpu_torch_reports_and_its_flags(monkeypatch):
    monkeypatch.setattr(cpu_layout, "_cpu_flags", lambda: {"avx2", "fma"})
    for capability, block in [("AVX512", 16), ("AVX2", 8), ("DEFAULT", 16), ("SVE256", 16)]:
        monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda c=capability: c)
        assert cpu_layout.onednn_channel_block() == block, capability
    # torch told to use AVX2 kernels on an AVX-512 CPU: oneDNN still blocks by 16
    monkeypatch.setattr(cpu_layout, "_cpu_flags", lambda: {"avx2", "avx512f"})
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX2")
    assert cpu_layout.onednn_channel_block() == 16


def test_the_default_network_trains_wholly_channels_last_on_both_blocks():
    net = DenseRegressionNet(NetConfig(stem=16, width=48, levels=(64, 96, 96)))
    assert plain_layout_convolutions(net, 8) == plain_layout_convolutions(net, 16) == []


@pytest.mark.slow
def test_the_layout_changes_neither_the_gradients_nor_the_model_after_it():
    # Batch norms in eval mode: in train mode their channels-last float32 backward sums the batch
    # in another order, and the stem's gradients then differ by up to 10 % of their largest on one
    # thread (1e-6 on two), plain convolutions or not; the convolutions' layouts are what is tested.
    torch.manual_seed(0)
    net = DenseRegressionNet(NetConfig(stem=8, width=8, levels=(8,))).eval()
    x = torch.randn(2, 1, 128, 128)

    def grads(layout):
        net.zero_grad(set_to_none=True)
        if layout is None:
            net(x)[-1].square().mean().backward()
        else:
            with layout as plain:
                assert plain == ["stem.1.skip.0", "stacks.0.down.skip.0"]
                net(x.contiguous(memory_format=torch.channels_last))[-1].square().mean().backward()
        return {k: p.grad.clone() for k, p in net.named_parameters()}

    reference, hooked = grads(None), grads(training_layout(net, block=16))
    for name in reference:
        scale = reference[name].abs().max()
        torch.testing.assert_close(hooked[name] / scale, reference[name] / scale, rtol=0, atol=1e-5)
    assert all(p.is_contiguous() for p in net.parameters())
    assert not any(m._forward_hooks or m._forward_pre_hooks for m in net.modules())


#: Trains each at-risk convolution shape and every narrow network shape for two steps in the layout
#: ``train-depth`` takes here, then runs them for inference (torch channels-last, ONNX Runtime).
_AT_RISK_SCRIPT = textwrap.dedent(
    """
    import sys, tempfile, pathlib, torch
    from torch import nn
    from handfusion.sensors.depth.cpu_layout import training_layout
    from handfusion.sensors.depth.network import DenseRegressionNet, export_onnx, for_inference, weights_fingerprint
    from handfusion.sensors.depth.runtime import NetConfig, OnnxMaps
    torch.set_num_threads(1)
    block = None if sys.argv[1] == "detected" else int(sys.argv[1])

    def say(what):
        print(what, flush=True)

    def train(model, x, name):
        say("train " + name)
        opt = torch.optim.SGD(model.parameters(), lr=1e-3)
        with training_layout(model, block):
            for _ in range(2):
                out = model(x.contiguous(memory_format=torch.channels_last))
                (out[-1] if isinstance(out, list) else out).square().mean().backward()
                opt.step()
                opt.zero_grad()

    for c_in in range(2, 17):
        for stride in (2, 3):
            for side in (64, 128):
                conv = nn.Sequential(nn.Conv2d(c_in, c_in, 3, 1, 1), nn.Conv2d(c_in, 16, 1, stride))
                train(conv, torch.randn(2, c_in, side, side), f"1x1 stride {stride} conv, {c_in} input channels, {side}x{side}")
    nets = [NetConfig(stem=c, width=16, levels=(16,)) for c in range(2, 16)]
    nets += [NetConfig(stem=16, width=c, levels=(c, c), stacks=2) for c in range(2, 16)]
    for net in nets:
        model = DenseRegressionNet(net)
        train(model, torch.randn(2, 1, 128, 128), str(net))
        say("infer (torch, channels-last) " + str(net))
        with torch.inference_mode():
            for_inference(model)(torch.randn(1, 1, 128, 128).contiguous(memory_format=torch.channels_last))
    folder = pathlib.Path(tempfile.mkdtemp())
    for net in (NetConfig(stem=4, width=4, levels=(4,)), NetConfig(stem=8, width=12, levels=(8,))):
        say("infer (ONNX Runtime) " + str(net))
        model = DenseRegressionNet(net).eval()
        path = export_onnx(model, folder / "net.onnx")
        OnnxMaps(path, weights_fingerprint(model.state_dict()))(torch.randn(1, 1, 128, 128).numpy())
    say("done")
    """
)


@pytest.mark.slow
@pytest.mark.parametrize("kernels, block", [("this CPU's", "detected"), ("AVX2", "8")])
def test_every_network_shape_trains_and_runs_on_this_cpu(kernels, block):
    """With this CPU's kernels and the block detected; and with oneDNN held to its AVX2 kernels
    (``ONEDNN_MAX_CPU_ISA``, a no-op on an AVX2 CPU) and the 8-channel block they use."""
    pytest.importorskip("onnxscript", reason="the ONNX export needs handfusion[train]")
    env = {**os.environ, **({"ONEDNN_MAX_CPU_ISA": "AVX2"} if kernels == "AVX2" else {})}
    run = subprocess.run([sys.executable, "-c", _AT_RISK_SCRIPT, block], capture_output=True, text=True, timeout=600, env=env)
    lines = run.stdout.strip().splitlines()
    if run.returncode != 0 or lines[-1:] != ["done"]:
        last = lines[-1] if lines else "before the first shape"
        pytest.fail(
            f"exit code {run.returncode} while running: {last} with {kernels} kernels, block {block} "
            f"(torch {torch.__version__}, {torch.backends.cpu.get_cpu_capability()}); "
            f"stderr: {run.stderr.strip()[-800:]}"
        )
