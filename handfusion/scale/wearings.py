"""``glove-dataset``: the glove models' training data, one piece per user and wearing, for
``train-glove --data``.

Piece ``(user, wear)`` is one fresh wearing of the glove by that simulated user
(:func:`~handfusion.sensors.glove.data.simulate_wear`, at 60 Hz, then kept at ``sample_hz``)
seeded by :func:`wear_seed` ``(seed, user, wear)`` alone, so it is the same wherever and in
whatever order it runs.  (``train-glove`` without ``--data`` draws its wearings from one
generator in turn, as it always has: the same kind of data, not the same numbers.)  Each shard
holds ``readings (n, S)`` float32 pF and ``angles (n, 20)`` float64 rad.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io.datasets import write_arrays
from ..sensors.glove.prepared_wearings import KIND
from .store import Plan, build_dataset


def wear_seed(seed: int, user: int, wear: int) -> int:
    """The seed of wearing ``wear`` of ``user`` in the dataset seeded ``seed``."""
    return int(np.random.SeedSequence([seed, user, wear, 0x610FE]).generate_state(1, np.uint32)[0])


@dataclass(frozen=True)
class WearingSet:
    """Users ``first_user ..`` (``users`` of them), ``wears`` wearings each of ``minutes`` min,
    kept at ``sample_hz`` Hz."""

    users: int = 100
    first_user: int = 100
    wears: int = 4
    minutes: float = 3.0
    sample_hz: float = 10.0
    seed: int = 0

    def __post_init__(self):
        if (
            min(self.users, self.wears) < 1
            or min(self.first_user, self.seed) < 0
            or not (self.minutes > 0 and self.sample_hz > 0)
        ):
            raise ValueError(f"users, wearings, minutes and rate must be positive, first user and seed non-negative: {self}")

    def plan(self) -> Plan:
        from ..sim.glove.simulator import GloveSimulator

        config = {
            "minutes_per_wear": self.minutes,
            "sample_hz": self.sample_hz,
            "seed": self.seed,
            "glove": GloveSimulator().to_dict(),
        }
        pieces = tuple(
            {"name": f"user{u:05d}-wear{w}", "user": u, "wear": w, "seed": wear_seed(self.seed, u, w)}
            for u in range(self.first_user, self.first_user + self.users)
            for w in range(self.wears)
        )
        return Plan(KIND, config, pieces)


def wearing_piece(folder: str, config: dict, piece: dict) -> dict:
    """Simulate and write one wearing (a worker's task); returns its files."""
    from ..sensors.glove.data import GLOVE_HZ, simulate_wear

    rng = np.random.default_rng(piece["seed"])
    rec = simulate_wear(piece["user"], 60.0 * config["minutes_per_wear"], rng)
    keep = max(int(round(GLOVE_HZ / config["sample_hz"])), 1)
    offset = int(rng.integers(keep))  # which of each `keep` neighbouring frames is kept
    return write_arrays(folder, piece["name"], {"readings": rec.readings[offset::keep], "angles": rec.angles[offset::keep]})


def make_wearings(folder, wearings: WearingSet, *, scheduler=None, workers=None, retries: int = 2, progress: bool = True):
    """Simulate every wearing of ``wearings`` not yet complete in ``folder``; returns the
    :class:`~.store.DatasetRun`.  Scheduling as in :func:`~.runner.run_pieces`."""
    return build_dataset(
        folder,
        wearings.plan(),
        wearing_piece,
        scheduler=scheduler,
        workers=workers,
        retries=retries,
        progress=progress,
        desc="wearings",
    )
