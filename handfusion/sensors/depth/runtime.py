"""A trained depth network as the estimator runs it, without torch: its shape, its ONNX export
run by ONNX Runtime, and the file of everything else it needs.

A trained model is three files side by side: ``W.pt`` (torch weights with their metadata, for
training, calibration and export: ``handfusion[train]``), ``W.onnx`` (the network, exported from
those weights and stamped with their fingerprint) and ``W.npz``, the *runtime file*: the network's
shape, the crop, the pose refiner, the confidence calibration and the fingerprint of the weights,
written whenever the weights file is (:func:`write_runtime_file`).  Tracking loads the ONNX and
runtime files only, so it never imports torch.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ...errors import ModelFileError, install_hint

#: ``format`` of a weights file (``W.pt``) and of a runtime file (``W.npz``).
WEIGHTS_FORMAT = "handfusion-depth-dense-v1"
RUNTIME_FORMAT = "handfusion-depth-runtime-v1"
#: Metadata key of an exported ONNX network: the fingerprint of the weights it was exported from.
ONNX_FINGERPRINT_KEY = "handfusion_weights_sha256"
#: How to get torch, for the commands that need it.
TRAIN_EXTRA_HINT = install_hint("train")
#: What a runtime file keeps of a weights file (all but the torch state).
_RUNTIME_FIELDS = ("net", "crop", "offset_radius_mm", "calibration", "training")


@dataclass(frozen=True)
class NetConfig:
    """Network shape.

    Attributes:
        input_size: crop side in pixels (128); the maps come out at ``input_size // 4``.
        stem: features after the stem; width: features at the output resolution.
        levels: features of the hourglass levels below the output resolution (one per level).
        stacks: hourglasses in sequence (intermediate supervision on each).
    """

    input_size: int = 128
    stem: int = 16
    width: int = 32
    levels: tuple[int, ...] = (48, 64, 64)
    stacks: int = 1

    def __post_init__(self):
        object.__setattr__(self, "levels", tuple(int(c) for c in self.levels))
        if self.input_size % 32 or self.input_size < 32:
            raise ValueError(f"input_size must be a multiple of 32, got {self.input_size}")
        if self.stacks < 1 or not self.levels:
            raise ValueError("the network needs at least one stack and one hourglass level")

    @property
    def output_size(self) -> int:
        return self.input_size // 4

    def to_dict(self) -> dict:
        d = asdict(self)
        d["levels"] = list(self.levels)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> NetConfig:
        return cls(**{**d, "levels": tuple(d["levels"])})


class OnnxMaps:
    """The exported network run by ONNX Runtime on one thread: ``images (B, 1, S, S)`` float32 ->
    maps ``(B, 105, S/4, S/4)`` float32 (the torch model's to float rounding, and faster on a CPU).

    Raises ``ValueError`` when the file was exported from other weights than ``fingerprint``'s
    (a stale export) and ``ImportError`` without onnxruntime.
    """

    def __init__(self, path, fingerprint: str):
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = 1  # one frame at a time: threads cost more than they give
        options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.path = Path(path)
        self.session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        exported = self.session.get_modelmeta().custom_metadata_map.get(ONNX_FINGERPRINT_KEY)
        if exported != fingerprint:
            raise ModelFileError(f"{self.path}: exported from other weights than these (re-export it with train-depth)")

    def __call__(self, images: np.ndarray) -> np.ndarray:
        return self.session.run(None, {"depth": np.ascontiguousarray(images, np.float32)})[0]


#: The package's depth models by name (``--weights NAME``): ``default`` (trained on SR300/SR305 frames)
#: and ``mixed-cameras`` (the default fine-tuned on half SR305-style, half randomised real-camera
#: frames; its runtime file only, torch-free; ``docs/training.md``).
SHIPPED_MODELS = {
    "default": Path(__file__).with_name("default_depth_model.pt"),
    "mixed-cameras": Path(__file__).with_name("mixed_cameras_depth_model.npz"),
}


def weights_file(name_or_path) -> Path:
    """The weights file a ``--weights`` value names: a shipped model's name or a path."""
    return SHIPPED_MODELS.get(str(name_or_path), Path(name_or_path))


def runtime_path(path) -> Path:
    """The runtime file of the model ``path`` names (its ``.pt``, ``.onnx`` or ``.npz``)."""
    return Path(path).with_suffix(".npz")


def write_runtime_file(payload: dict, fingerprint: str, path) -> Path:
    """Write the runtime file of a weights file's ``payload`` (its refiner as arrays, the rest as
    JSON) for the weights whose :func:`~.network.weights_fingerprint` is ``fingerprint``;
    atomically, to ``runtime_path(path)``."""
    meta = {"format": RUNTIME_FORMAT, "fingerprint": fingerprint, **{k: payload.get(k) for k in _RUNTIME_FIELDS}}
    arrays = {}
    refiner = payload.get("refiner")
    if refiner:
        meta["refiner"] = {"report": str(refiner.get("report", "")), "layers": len(refiner["weights"])}
        arrays["refiner_mean"], arrays["refiner_std"] = _array(refiner["mean"]), _array(refiner["std"])
        for k, (w, b) in enumerate(zip(refiner["weights"], refiner["biases"])):
            arrays[f"refiner_weight_{k}"], arrays[f"refiner_bias_{k}"] = _array(w), _array(b)
    out = runtime_path(path)
    tmp = out.with_name(out.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), **arrays)
    os.replace(tmp, out)
    return out


def read_runtime_file(path) -> dict:
    """A runtime file's contents as a weights payload without ``state_dict`` but with the
    ``fingerprint`` of the weights; ``FileNotFoundError`` or ``ModelFileError`` naming the file."""
    path = runtime_path(path)

    def load(p):
        with np.load(p, allow_pickle=False) as data:
            return {**json.loads(str(data["meta"])), "arrays": {k: data[k] for k in data.files if k != "meta"}}

    meta = read_model_file(path, load, "depth model runtime file", RUNTIME_FORMAT)
    arrays = meta.pop("arrays")
    refiner = meta.get("refiner")
    if refiner:
        try:
            layers = range(int(refiner["layers"]))
            meta["refiner"] = {
                "mean": arrays["refiner_mean"],
                "std": arrays["refiner_std"],
                "report": refiner.get("report", ""),
                "weights": [arrays[f"refiner_weight_{k}"] for k in layers],
                "biases": [arrays[f"refiner_bias_{k}"] for k in layers],
            }
        except KeyError as exc:
            raise ModelFileError(f"{path}: the pose refiner lacks {exc.args[0]}") from None
    return meta


def read_model_file(path, load, what: str, expected_format: str) -> dict:
    """``load(path)``, a dict of format ``expected_format``; else ``FileNotFoundError`` or
    ``ModelFileError`` (a ``ValueError``) naming the file and saying what it is not (``what``: the kind of file)."""
    try:
        contents = load(path)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such {what}") from None
    except Exception as exc:  # a damaged or foreign file
        raise ModelFileError(f"{path}: not a readable {what} ({type(exc).__name__})") from None
    if not isinstance(contents, dict) or contents.get("format") != expected_format:
        found = contents.get("format") if isinstance(contents, dict) else type(contents).__name__
        raise ModelFileError(f"{path}: not a handfusion {what} (format {found!r})")
    return contents


def _array(value) -> np.ndarray:
    """A tensor's or an array's values as a numpy array."""
    return np.asarray(value.numpy() if hasattr(value, "numpy") else value)
