"""The dense-regression network (after Wan et al., CVPR 2018): a small hourglass on a depth crop.

Input ``(B, 1, S, S)`` normalised depth (S = 128 by default), output ``(B, 5 * 21, S/4, S/4)``:
per joint a 2D heat map, a 3D heat map (offset distance) and a unit 3D offset vector (x, y, z).
Sized for real time on one CPU thread: a 7x7 stride-2 stem, one stride-2 residual block, one
hourglass of three levels (Wan et al. stack two hourglasses of 128 features; see ``NetConfig``).
"""

from __future__ import annotations

import hashlib
import logging
import warnings
from pathlib import Path

import torch
from torch import nn

from ... import conventions as cv
from .runtime import ONNX_FINGERPRINT_KEY, NetConfig

N_JOINTS = cv.N_HD_JOINTS


def _conv_bn(c_in: int, c_out: int, k: int = 3, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, k, stride, k // 2, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class Residual(nn.Module):
    """Two 3x3 convolutions with a skip (1x1 projection when the shape changes)."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
            nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False),
            nn.BatchNorm2d(c_out),
        )
        self.skip = (
            nn.Identity()
            if (c_in == c_out and stride == 1)
            else nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))
        )
        self.act = nn.ReLU(inplace=True)

    def forward(self, x):
        return self.act(self.body(x) + self.skip(x))


class Hourglass(nn.Module):
    """Recursive hourglass: a skip branch at this resolution plus pool -> deeper -> upsample."""

    def __init__(self, c: int, levels: tuple[int, ...]):
        super().__init__()
        c_low = levels[0]
        self.skip = Residual(c, c)
        self.down = Residual(c, c_low, stride=2)
        self.inner = Hourglass(c_low, levels[1:]) if len(levels) > 1 else Residual(c_low, c_low)
        self.up = nn.Sequential(nn.Conv2d(c_low, c, 1, bias=False), nn.BatchNorm2d(c))

    def forward(self, x):
        low = self.up(self.inner(self.down(x)))
        return torch.relu(self.skip(x) + nn.functional.interpolate(low, scale_factor=2.0, mode="nearest"))


class DenseRegressionNet(nn.Module):
    """Depth crop ``(B, 1, S, S)`` -> list (one per stack) of ``(B, 105, S/4, S/4)`` maps.

    Channels ``[0, 21)`` 2D heat maps, ``[21, 42)`` 3D heat maps, ``[42, 105)`` unit offset vectors
    as ``(21, 3)`` (joint-major).  Raw (linear) outputs, L2-regressed to their targets.
    """

    def __init__(self, config: NetConfig | None = None):
        super().__init__()
        self.config = NetConfig() if config is None else config
        c = self.config
        self.stem = nn.Sequential(_conv_bn(1, c.stem, 7, 2), Residual(c.stem, c.width, stride=2))
        self.stacks = nn.ModuleList([Hourglass(c.width, c.levels) for _ in range(c.stacks)])
        self.heads = nn.ModuleList(
            [nn.Sequential(_conv_bn(c.width, c.width), nn.Conv2d(c.width, 5 * N_JOINTS, 1)) for _ in range(c.stacks)]
        )
        self.remaps = nn.ModuleList([nn.Conv2d(5 * N_JOINTS, c.width, 1) for _ in range(c.stacks - 1)])

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        f = self.stem(x)
        outs = []
        for k, (hg, head) in enumerate(zip(self.stacks, self.heads)):
            f = hg(f)
            out = head(f)
            outs.append(out)
            if k < len(self.remaps):
                f = f + self.remaps[k](out)
        return outs


def split_maps(out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(B, 105, s, s)`` -> hm2d ``(B, 21, s, s)``, hm3d ``(B, 21, s, s)``, vectors ``(B, 21, 3, s, s)``."""
    b, _, h, w = out.shape
    return out[:, :N_JOINTS], out[:, N_JOINTS : 2 * N_JOINTS], out[:, 2 * N_JOINTS :].reshape(b, N_JOINTS, 3, h, w)


def for_inference(model: DenseRegressionNet) -> DenseRegressionNet:
    """A copy of ``model`` for inference on a CPU: every batch norm folded into the convolution
    before it (the same function in eval mode, one pass over the features fewer) and the weights
    in channels-last layout (oneDNN's fast path).  Feed it channels-last input; the outputs agree
    with ``model.eval()``'s to float rounding."""
    import copy

    from torch.nn.utils.fusion import fuse_conv_bn_eval

    folded = copy.deepcopy(model).eval()
    for seq in [m for m in folded.modules() if isinstance(m, nn.Sequential)]:
        layers = list(seq)
        for i in range(len(layers) - 1):
            if isinstance(layers[i], nn.Conv2d) and isinstance(layers[i + 1], nn.BatchNorm2d):
                seq[i] = fuse_conv_bn_eval(layers[i], layers[i + 1])
                seq[i + 1] = nn.Identity()
    return folded.to(memory_format=torch.channels_last)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def weights_fingerprint(state_dict) -> str:
    """SHA-256 of a state dict's names and tensor bytes: ties an exported network to its weights."""
    h = hashlib.sha256()
    for name in sorted(state_dict):
        h.update(name.encode())
        h.update(state_dict[name].detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def model_from_onnx(path, config: NetConfig, images: torch.Tensor) -> DenseRegressionNet:
    """The network of an ONNX export (:func:`export_onnx`) of a ``config`` network, to train again.

    The export holds each convolution with its batch norm folded in (weights ``w g / s``, bias
    ``b - m g / s``); the statistics are gone.  Each batch norm is rebuilt from the statistics of
    its input on ``images (B, 1, S, S)`` (crops like the training's): running mean ``m'`` and
    variance ``v'``, scale ``sqrt(v' + eps)`` and shift ``bias + m'``.  In eval mode that is the
    exported function exactly; in training, where a batch's own statistics normalise, it starts
    near it (an identity batch norm would instead rescale every layer's output to unit variance).
    ``ValueError`` naming the file where it is not an export of a ``config`` network or computes
    other maps than the rebuilt one."""
    import onnx
    from onnx import numpy_helper

    path = Path(path)
    try:
        graph = onnx.load(str(path)).graph
    except Exception as exc:  # a truncated or foreign file: onnx raises its own kinds
        raise ValueError(f"{path}: not an ONNX file ({exc})") from None
    arrays = {i.name.removeprefix("model."): numpy_helper.to_array(i) for i in graph.initializer}
    model = DenseRegressionNet(config).eval()
    modules = dict(model.named_modules())
    norms = {}  # batch norm name -> its folded shift
    with torch.no_grad():
        for name, conv in modules.items():
            if not isinstance(conv, nn.Conv2d):
                continue
            parent, _, index = name.rpartition(".")
            norm = modules.get(f"{parent}.{int(index) + 1}") if index.isdigit() else None
            folded = isinstance(norm, nn.BatchNorm2d)
            keys = (f"{name}.weight", f"{name}.weight_bias" if folded else f"{name}.bias")
            for key, shape in zip(keys, (conv.weight.shape, (conv.out_channels,))):
                if key.endswith(".bias") and conv.bias is None:
                    continue
                if key not in arrays or tuple(arrays[key].shape) != tuple(shape):
                    raise ValueError(f"{path}: not an export of a {config} network (no {key} of shape {tuple(shape)})")
            conv.weight.copy_(torch.from_numpy(arrays[keys[0]].copy()))
            if folded:
                norms[f"{parent}.{int(index) + 1}"] = torch.from_numpy(arrays[keys[1]].copy())
                norm.weight.fill_(1.0)
                norm.running_mean.zero_()
                norm.running_var.fill_(1.0 - norm.eps)  # the identity: (x - 0) / sqrt(1 - eps + eps)
                norm.bias.copy_(norms[f"{parent}.{int(index) + 1}"])
            elif conv.bias is not None:
                conv.bias.copy_(torch.from_numpy(arrays[keys[1]].copy()))
        stats = {}

        def record(name):
            def hook(_module, args):
                x = args[0].double()
                stats[name] = (x.mean(dim=(0, 2, 3)), x.var(dim=(0, 2, 3), unbiased=False))

            return hook

        handles = [modules[n].register_forward_pre_hook(record(n)) for n in norms]
        try:
            exported = model(images)[-1]
        finally:
            for h in handles:
                h.remove()
        for name, shift in norms.items():
            norm, (mean, var) = modules[name], stats[name]
            norm.running_mean.copy_(mean.float())
            norm.running_var.copy_(var.float())
            norm.weight.copy_(torch.sqrt(var + norm.eps).float())
            norm.bias.copy_((shift.double() + mean).float())
        _check_against_onnx(path, model, images, exported)
    return model


def _check_against_onnx(path: Path, model: DenseRegressionNet, images: torch.Tensor, before: torch.Tensor) -> None:
    """ValueError unless the rebuilt ``model`` computes the export's maps on ``images`` (and the
    rebuilt batch norms kept the function: ``before``, the maps with identity norms)."""
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    expected = torch.from_numpy(session.run(None, {session.get_inputs()[0].name: images.numpy()})[0])
    rebuilt = model(images)[-1]
    scale = float(expected.abs().max()) or 1.0
    for got in (before, rebuilt):
        if got.shape != expected.shape or float((got - expected).abs().max()) > 1e-3 * scale:
            raise ValueError(f"{path}: computes other maps than the {model.config} network rebuilt from it")


class _LastStack(nn.Module):
    def __init__(self, model: DenseRegressionNet):
        super().__init__()
        self.model = model

    def forward(self, x):
        return self.model(x)[-1]


def export_onnx(model: DenseRegressionNet, path) -> Path:
    """Write the last stack's maps of ``model`` as one ONNX file (input ``depth (B, 1, S, S)``, output
    ``maps (B, 105, S/4, S/4)``, the batch dynamic) with :func:`weights_fingerprint` in its metadata.
    Needs the ``onnx`` and ``onnxscript`` packages (``pip install handfusion[train]``)."""
    path = Path(path)
    model = model.eval()
    s = model.config.input_size
    exporter_log = logging.getLogger("torch.onnx")
    level = exporter_log.level
    exporter_log.setLevel(logging.ERROR)  # it notes operators of packages this network does not use
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            program = torch.onnx.export(
                _LastStack(model).eval(),
                (torch.zeros(2, 1, s, s),),
                None,
                input_names=["depth"],
                output_names=["maps"],
                dynamic_shapes={"x": {0: torch.export.Dim("batch")}},
                dynamo=True,
                optimize=True,
                external_data=False,
                verbose=False,
            )
    finally:
        exporter_log.setLevel(level)
    program.model.metadata_props[ONNX_FINGERPRINT_KEY] = weights_fingerprint(model.state_dict())
    tmp = path.with_suffix(path.suffix + ".tmp")
    program.save(tmp, external_data=False)
    tmp.replace(path)
    return path
