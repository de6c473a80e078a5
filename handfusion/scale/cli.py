"""``handfusion simulate-dataset | depth-dataset | glove-dataset``: register with :func:`add_commands`;
:func:`add_cluster_arguments` gives any command ``--scheduler``, ``--workers``, ``--serial`` and ``--retries``.

Bad input (a folder of other settings, an unreachable scheduler, a bad scenario) ends, through
``handfusion.arguments.run_command``, in one line and exit code 2; pieces that still fail after their retries are named in one line, exit code 1,
and every other piece is kept for a rerun.
"""

from __future__ import annotations

import sys

from ..arguments import non_negative_int, positive_float, positive_int, resolution
from ..errors import ExitCode


def add_cluster_arguments(p) -> None:
    """``--scheduler ADDRESS``, ``--workers N``, ``--serial`` and ``--retries N`` on an argparse parser."""
    g = p.add_argument_group("where the pieces run (default: a local Dask cluster of one worker per core)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://head-node:8786")
    g.add_argument("--workers", type=positive_int, help="local worker processes (default: one per core; 1 runs in this process)")
    g.add_argument("--serial", action="store_true", help="run every piece in this process, one after the other (= --workers 1)")
    g.add_argument("--retries", type=non_negative_int, default=2, help="runs again of a piece that fails (default 2)")


def _build(args, build, dataset, what: str) -> int:
    from ..io.datasets import MANIFEST
    from .runner import PiecesFailed

    try:
        done = build(
            args.output,
            dataset,
            scheduler=args.scheduler,
            workers=1 if args.serial else args.workers,
            retries=args.retries,
            progress=not args.quiet,
        )
    except PiecesFailed as exc:  # not bad input: the run did not make every piece
        print(f"handfusion {args.command}: error: {exc}", file=sys.stderr)
        print(f"{args.output}/{MANIFEST} lists the complete ones; the same command again makes only the rest", file=sys.stderr)
        return ExitCode.FAILED
    run = done.run
    rate = f", {len(run.ran) / run.seconds:.2f} per s" if run.ran and run.seconds > 0 else ""
    print(
        f"{done.folder}: {len(run.names)} {what}: {len(run.ran)} made now ({run.where}, {run.seconds:.1f} s{rate}), "
        f"{len(run.skipped)} already complete"
    )
    print(f"manifest: {done.folder / MANIFEST}")
    return 0


def _cmd_simulate_dataset(args) -> int:
    from ..sim.scenarios import DEFAULT_SCENARIO, Scenario
    from .sessions import SessionSet, simulate_dataset

    scenario = Scenario.from_argument(args.scenario or DEFAULT_SCENARIO, args.duration)
    sessions = SessionSet(
        args.sessions, scenario.duration_s, scenario, args.seed, args.first_user, args.users, args.side, args.resolution
    )
    return _build(args, simulate_dataset, sessions, "sessions")


def _cmd_depth_dataset(args) -> int:
    from .frames import FrameSet, make_frames

    return _build(args, make_frames, FrameSet(args.frames, args.shard_frames, args.seed), "shards of frames")


def _cmd_glove_dataset(args) -> int:
    from .wearings import WearingSet, make_wearings

    wearings = WearingSet(args.users, args.first_user, args.wears, args.minutes, args.sample_hz, args.seed)
    return _build(args, make_wearings, wearings, "wearings")


def add_commands(subparsers) -> None:
    """Register ``simulate-dataset``, ``depth-dataset`` and ``glove-dataset`` on an argparse ``subparsers``."""
    p = subparsers.add_parser("simulate-dataset", help="many simulated sessions, one recording each, with a manifest")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="dataset folder (a rerun completes what is missing)")
    p.add_argument("--sessions", type=positive_int, required=True, help="number of sessions")
    p.add_argument(
        "--duration", type=positive_float, default=60.0, help="seconds per session (default 60; a scenario file sets its own)"
    )
    p.add_argument(
        "--scenario", help="visible, partly_occluded, fully_occluded, out_of_view, holding_object, mixed (default) or a JSON file"
    )
    p.add_argument("--seed", type=non_negative_int, default=0, help="dataset seed; session k's seed derives from it and k")
    p.add_argument("--first-user", type=non_negative_int, default=0, help="session k is user FIRST_USER + k (default 0)")
    p.add_argument("--users", type=positive_int, help="cycle through this many users (default: a new user per session)")
    p.add_argument("--side", choices=("right", "left"), default="right")
    p.add_argument("--resolution", type=resolution, default=(320, 240), help="depth image WxH (default 320x240)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_cluster_arguments(p)
    p.set_defaults(run=_cmd_simulate_dataset)

    p = subparsers.add_parser("depth-dataset", help="the depth network's training frames in shards, for train-depth --data")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="dataset folder (a rerun completes what is missing)")
    p.add_argument("--frames", type=positive_int, required=True, help="number of frames (about 78 KB each)")
    p.add_argument("--shard-frames", type=positive_int, default=1024, help="frames per shard (default 1024)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="frame i is the one train-depth --seed SEED makes as frame i")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_cluster_arguments(p)
    p.set_defaults(run=_cmd_depth_dataset)

    p = subparsers.add_parser("glove-dataset", help="the glove models' training wearings, for train-glove --data")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="dataset folder (a rerun completes what is missing)")
    p.add_argument("--users", type=positive_int, default=100, help="number of users (default 100)")
    p.add_argument("--first-user", type=non_negative_int, default=100, help="first user (default 100, the shipped models' users)")
    p.add_argument("--wears", type=positive_int, default=4, help="fresh wearings per user (default 4)")
    p.add_argument("--minutes", type=positive_float, default=3.0, help="minutes per wearing (default 3)")
    p.add_argument(
        "--sample-hz", type=positive_float, default=10.0, help="frames kept per second of the 60 Hz glove (default 10)"
    )
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_cluster_arguments(p)
    p.set_defaults(run=_cmd_glove_dataset)
