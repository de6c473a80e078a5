"""Prepared depth training frames (``depth-dataset``) read back for ``train-depth --data``.

A folder of the dataset format (:mod:`handfusion.io.datasets`) of kind :data:`KIND`; shard ``k``
holds frames ``[k * shard_frames, (k + 1) * shard_frames)``, each field one ``(n, ...)`` ``.npy``
array:

| field | shape | dtype | |
|---|---|---|---|
| ``image`` | (n, 128, 128) | float32 | network input, depth normalised across the crop cube |
| ``points`` | (n, 32, 32, 3) | float32 | mm, observed points about the crop centre |
| ``valid`` | (n, 32, 32) | bool | output pixels with depth in the cube |
| ``joints`` | (n, 21, 3) | float32 | mm, H_D joints about the crop centre |
| ``grid`` | (n, 21, 2) | float32 | the joints on the output grid (column, row) |

About 78 KB per frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import InputError
from ...io.datasets import read_arrays, require_complete
from .crop import CropConfig
from .synth.config import SceneConfig

KIND = "depth training frames"
FIELDS = ("image", "points", "valid", "joints", "grid")


def scene_and_crop(config: dict) -> tuple[SceneConfig, CropConfig]:
    """The scene and crop a prepared set's manifest ``config`` was made with."""
    scene = {k: tuple(v) if isinstance(v, list) else v for k, v in config["scene"].items()}
    return SceneConfig(**scene), CropConfig(**config["crop"])


class FrameShards:
    """The frames of a complete ``depth-dataset`` folder, memory-mapped, for ``train(frames=...)``.

    Attributes: ``folder``, ``seed``, ``crop`` (:class:`~handfusion.sensors.depth.crop.CropConfig`),
    ``jitter_mm``, and ``len()`` frames.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        manifest = require_complete(self.folder, KIND)
        config = manifest["config"]
        self.seed = int(config["seed"])
        _, self.crop = scene_and_crop(config)
        self.jitter_mm = tuple(config["jitter_mm"])
        self._shards = [read_arrays(self.folder, p) for p in manifest["pieces"]]
        self._starts = np.array([p["start"] for p in manifest["pieces"]])
        if not np.array_equal(self._starts, np.cumsum([0] + [len(s["image"]) for s in self._shards[:-1]])):
            raise InputError(f"{self.folder / 'manifest.json'}: the shards do not cover consecutive frames")
        self._n = int(self._starts[-1] + len(self._shards[-1]["image"]))

    def __len__(self) -> int:
        return self._n

    def check(self, config) -> None:
        """:class:`InputError` unless frames of this set fit a training of ``config`` (its crop)."""
        if config.crop != self.crop:
            raise InputError(f"{self.folder}: frames cropped as {self.crop}, the training crops as {config.crop}")

    def arrays(self, indices) -> dict[str, np.ndarray]:
        """The fields of frames ``indices (B,)`` (taken modulo the number of frames), each ``(B, ...)``."""
        idx = np.asarray(indices, np.int64) % self._n
        shard = np.searchsorted(self._starts, idx, side="right") - 1
        out = {f: np.empty((len(idx),) + self._shards[0][f].shape[1:], self._shards[0][f].dtype) for f in FIELDS}
        for s in np.unique(shard):  # the shards the batch touches (one or two for consecutive frames)
            sel = shard == s
            local = idx[sel] - self._starts[s]
            for f in FIELDS:
                out[f][sel] = self._shards[s][f][local]
        return out

    def batch(self, indices) -> dict:
        """Frames ``indices`` as the tensors of :func:`~handfusion.sensors.depth.training.collate`."""
        import torch

        a = self.arrays(indices)
        return {"image": torch.from_numpy(a["image"][:, None]), **{f: torch.from_numpy(a[f]) for f in FIELDS[1:]}}
