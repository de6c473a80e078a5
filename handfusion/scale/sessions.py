"""``simulate-dataset``: many simulated sessions, one recording each, as independent pieces.

Session ``k`` of a dataset is user ``first_user + k`` (or ``first_user + k % users``) with the
simulator seed :func:`session_seed` ``(seed, k)``: it depends on nothing but the dataset's
settings and ``k``, so the same session comes out wherever and in whatever order it runs, and
a dataset can be extended by asking for more sessions in the same folder.  Recordings are
written with one flush at the end (no wall-clock flushes), so their bytes are identical too;
a session is written as ``NAME.mcap.partial`` and renamed when closed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.datasets import file_entry
from .store import Plan, build_dataset

KIND = "simulated sessions"
#: Flush interval of dataset recordings (s): long enough never to flush on the wall clock.
NO_WALL_CLOCK_FLUSH_S = 1e9


def session_seed(seed: int, index: int) -> int:
    """The simulator seed of session ``index`` of the dataset seeded ``seed``."""
    return int(np.random.SeedSequence([seed, index, 0x5E55]).generate_state(1, np.uint32)[0])


@dataclass(frozen=True)
class SessionSet:
    """The sessions of a dataset (s, px).  ``scenario`` is a :class:`~handfusion.sim.scenarios.Scenario`
    (``None``: the mixed scenario over ``duration_s``); it sets the duration when given."""

    sessions: int
    duration_s: float = 60.0
    scenario: object = None
    seed: int = 0
    first_user: int = 0
    users: int | None = None
    side: str = "right"
    resolution: tuple[int, int] = (320, 240)

    def __post_init__(self):
        from ..sim.scenarios import DEFAULT_SCENARIO, Scenario

        if self.sessions < 1 or self.seed < 0 or self.first_user < 0 or (self.users is not None and self.users < 1):
            raise ValueError(f"sessions and users must be positive, seed and first user non-negative: {self}")
        if self.scenario is None:
            object.__setattr__(self, "scenario", Scenario.from_name(DEFAULT_SCENARIO, self.duration_s))
        object.__setattr__(self, "duration_s", self.scenario.duration_s)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f"session-{k:05d}" for k in range(self.sessions))

    def plan(self) -> Plan:
        config = {
            "duration_s": self.duration_s,
            "scenario": self.scenario.to_dict(),
            "seed": self.seed,
            "first_user": self.first_user,
            "users": self.users,
            "side": self.side,
            "resolution": list(self.resolution),
        }
        pieces = tuple(
            {
                "name": name,
                "index": k,
                "seed": session_seed(self.seed, k),
                "file": f"{name}.mcap",
                "user": self.first_user + (k % self.users if self.users else k),
            }
            for k, name in enumerate(self.names)
        )
        return Plan(KIND, config, pieces)


def session_config(config: dict, piece: dict):
    """The :class:`~handfusion.sim.session.SessionConfig` of one piece of a plan."""
    from ..camera import CameraIntrinsics
    from ..sim.scenarios import Scenario
    from ..sim.session import SessionConfig

    scenario = Scenario.from_dict(config["scenario"])
    return SessionConfig(
        duration_s=scenario.duration_s,
        scenario=scenario,
        seed=piece["seed"],
        user=piece["user"],
        side=config["side"],
        intrinsics=CameraIntrinsics.sr300_like(*config["resolution"]),
    )


def simulate_piece(folder: str, config: dict, piece: dict) -> dict:
    """Simulate one session into ``folder`` (a worker's task); returns its files."""
    from ..sim.session import simulate_session

    path = Path(folder) / piece["file"]
    tmp = path.with_name(path.name + ".partial")
    simulate_session(session_config(config, piece), tmp, flush_interval_s=NO_WALL_CLOCK_FLUSH_S)
    os.replace(tmp, path)
    return {"recording": file_entry(Path(folder), piece["file"])}


def recover_piece(folder, config: dict, piece: dict) -> dict | None:
    """The files of a session finished but not yet in the manifest: complete, and the asked session."""
    from ..errors import RecordingError
    from ..io.recording.reader import read_recording

    path = Path(folder) / piece["file"]
    if not path.exists():
        return None
    try:
        rec = read_recording(path)
    except RecordingError:
        return None
    if (
        not rec.complete
        or rec.metadata.get("seed") != piece["seed"]
        or rec.metadata.get("user", {}).get("index") != piece["user"]
    ):
        return None
    return {"recording": file_entry(Path(folder), piece["file"])}


def simulate_dataset(
    folder,
    sessions: SessionSet,
    *,
    scheduler=None,
    workers=None,
    retries: int = 2,
    progress: bool = True,
    piece_fn=simulate_piece,
):
    """Simulate every session of ``sessions`` not yet complete in ``folder``; returns the
    :class:`~.store.DatasetRun` (``run.ran``: the sessions simulated now, ``run.skipped``: those
    found complete).  Scheduling as in :func:`~.runner.run_pieces`."""
    return build_dataset(
        folder,
        sessions.plan(),
        piece_fn,
        recover=recover_piece,
        scheduler=scheduler,
        workers=workers,
        retries=retries,
        progress=progress,
        desc="sessions",
    )
