"""``depth-dataset``: the depth network's training frames, prepared in shards for ``train-depth --data``.

Frame ``i`` is :func:`~handfusion.sensors.depth.training.training_sample` of
``frame_rng(seed, i)``, exactly what the on-the-fly training generates for it, so training on a
prepared set of ``N`` frames seeded ``seed`` is step for step the on-the-fly run with that seed
for its first ``N / batch`` steps (then it goes round the set again).  Shard ``k`` holds frames
``[k * shard_frames, (k + 1) * shard_frames)``, its fields as
:mod:`handfusion.sensors.depth.prepared_frames` reads them back; about 78 KB per frame.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..io.datasets import write_arrays
from ..sensors.depth.prepared_frames import KIND, scene_and_crop
from .store import Plan, build_dataset

#: SceneConfig fields of randomised cameras and real backgrounds, which these frames do not use.
_RANDOM_CAMERA_FIELDS = (
    "cameras",
    "egocentric_share",
    "held_object_share",
    "backgrounds",
    "background_unit_mm",
    "background_share",
)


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


def frames_piece(folder: str, config: dict, piece: dict) -> dict:
    """Generate and write one shard of frames (a worker's task); returns its files."""
    from ..sensors.depth.synth.frames import frame_rng
    from ..sensors.depth.training import training_sample

    scene, crop = scene_and_crop(config)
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
