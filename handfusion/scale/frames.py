"""``depth-dataset``: the depth network's training frames, prepared in shards for ``train-depth --data``.

Frame ``i`` is :func:`~handfusion.sensors.depth.training.training_sample` of
``frame_rng(seed, i)``, exactly what the on-the-fly training generates for it, so training on a
prepared set of ``N`` frames seeded ``seed`` is step for step the on-the-fly run with that seed
for its first ``N / batch`` steps (then it goes round the set again).  Shard ``k`` holds frames
``[k * shard_frames, (k + 1) * shard_frames)``, each field one ``(n, ...)`` ``.npy`` array:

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

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..io.joint_files import InputError
from .store import Plan, build_dataset, read_arrays, require_complete, write_arrays

KIND = "depth training frames"
#: SceneConfig fields of randomised cameras and real backgrounds, which these frames do not use.
_RANDOM_CAMERA_FIELDS = (
    "cameras",
    "egocentric_share",
    "held_object_share",
    "backgrounds",
    "background_unit_mm",
    "background_share",
)
FIELDS = ("image", "points", "valid", "joints", "grid")


@dataclass(frozen=True)
class FrameSet:
    """``frames`` training frames seeded ``seed``, in shards of ``shard_frames``; the crop and
    the crop-centre jitter are the training's (:class:`~handfusion.sensors.depth.training.TrainConfig`)."""

    frames: int
    shard_frames: int = 1024
    seed: int = 0

    def __post_init__(self):
        if self.frames < 1 or self.shard_frames < 1 or self.seed < 0:
            raise ValueError(f"frames and shard size must be positive, the seed non-negative: {self}")

    def plan(self) -> Plan:
        from ..sensors.depth.synth.config import SceneConfig
        from ..sensors.depth.training import TrainConfig

        train = TrainConfig(seed=self.seed)
        # The default scene's frames; its settings written as before the randomised cameras
        # existed (their fields left out), so folders prepared then still match.
        scene = {k: v for k, v in asdict(SceneConfig()).items() if k not in _RANDOM_CAMERA_FIELDS}
        config = {
            "seed": self.seed,
            "shard_frames": self.shard_frames,
            "crop": asdict(train.crop),
            "jitter_mm": list(train.jitter_mm),
            "scene": scene,
        }
        starts = range(0, self.frames, self.shard_frames)
        pieces = tuple(
            {"name": f"shard-{k:05d}", "start": lo, "stop": min(lo + self.shard_frames, self.frames)}
            for k, lo in enumerate(starts)
        )
        return Plan(KIND, config, pieces)


def _scene_and_crop(config: dict):
    from ..sensors.depth.crop import CropConfig
    from ..sensors.depth.synth.config import SceneConfig

    scene = {k: tuple(v) if isinstance(v, list) else v for k, v in config["scene"].items()}
    return SceneConfig(**scene), CropConfig(**config["crop"])


def frames_piece(folder: str, config: dict, piece: dict) -> dict:
    """Generate and write one shard of frames (a worker's task); returns its files."""
    from ..sensors.depth.synth.frames import frame_rng
    from ..sensors.depth.training import training_sample

    scene, crop = _scene_and_crop(config)
    jitter = tuple(config["jitter_mm"])
    samples = [training_sample(frame_rng(config["seed"], i), scene, crop, jitter) for i in range(piece["start"], piece["stop"])]
    arrays = {
        "image": np.stack([s[0].image for s in samples]),
        "points": np.stack([s[0].points for s in samples]),
        "valid": np.stack([s[0].valid for s in samples]),
        "joints": np.stack([s[1] for s in samples]),
        "grid": np.stack([s[2] for s in samples]),
    }
    return write_arrays(folder, piece["name"], arrays)


def make_frames(folder, frames: FrameSet, *, scheduler=None, workers=None, retries: int = 2, progress: bool = True):
    """Generate every shard of ``frames`` not yet complete in ``folder``; returns the
    :class:`~.store.DatasetRun`.  Scheduling as in :func:`~.runner.run_pieces`."""
    return build_dataset(
        folder,
        frames.plan(),
        frames_piece,
        scheduler=scheduler,
        workers=workers,
        retries=retries,
        progress=progress,
        desc="frame shards",
    )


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
        _, self.crop = _scene_and_crop(config)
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
