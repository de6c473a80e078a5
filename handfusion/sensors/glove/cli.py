"""Command-line subcommands of the glove estimator: ``train-glove`` and ``evaluate-glove``.

``handfusion.cli`` registers them with :func:`add_commands`.  Errors in what the user gave end,
through ``handfusion.arguments.run_command``, in a one-line message and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ...arguments import positive_float, positive_int
from ...errors import InputError


def ridge_path_for(path) -> Path:
    """Where ``train-glove -o PATH`` writes the ridge baseline: ``<stem>_ridge.npz`` beside ``PATH``."""
    path = Path(path)
    return path.with_name(f"{path.stem}_ridge.npz")


def _cmd_train_glove(args) -> int:
    from dataclasses import replace

    from .data import TRAIN_USERS
    from .model import DEFAULT_MODEL_PATH, DEFAULT_RIDGE_PATH, NORMALISED_MODEL_PATH, NORMALISED_RIDGE_PATH
    from .train import LayoutConfig, train_default_models

    first = TRAIN_USERS.start
    users = range(first, first + args.users)
    config = replace(LayoutConfig(), epochs=args.epochs)
    normalised = not args.raw
    shipped = (NORMALISED_MODEL_PATH, NORMALISED_RIDGE_PATH) if normalised else (DEFAULT_MODEL_PATH, DEFAULT_RIDGE_PATH)
    out = Path(args.output) if args.output else shipped[0]
    ridge_out = ridge_path_for(out) if args.output else shipped[1]
    if args.data:
        run = _train_on_data(args.data, args.seed, config, progress=not args.quiet, normalised=normalised)
    else:
        print(
            f"training glove models on users {users.start}-{users.stop - 1}, {args.wears} wearings each, "
            f"{args.minutes:g} min per wearing (seed {args.seed}; "
            f"{'readings normalised per wear' if normalised else 'raw readings'})"
        )
        run = train_default_models(
            users, args.wears, args.minutes, args.seed, progress=not args.quiet, config=config, normalised=normalised
        )
    run.layout.save(out)
    run.ridge.save(ridge_out)
    for model, path in ((run.layout, out), (run.ridge, ridge_out)):
        print(f"  {model.kind:<7} model: {model.n_parameters:,} parameters, {path.stat().st_size / 1024:.0f} KiB -> {path}")
    print(f"{run.n_frames:,} frames from {run.n_wears} wearings; trained in {run.seconds / 60:.1f} min")
    return 0


def _train_on_data(folder, seed: int, config, progress: bool, normalised: bool = False):
    from ...sim.glove.simulator import GloveSimulator
    from .prepared_wearings import load_wearings
    from .train import fit_default_models

    readings, angles, groups, info = load_wearings(folder)
    print(
        f"training glove models on {folder}: users {info['users'][0]}-{info['users'][1]}, {int(groups.max()) + 1} wearings, "
        f"{len(groups):,} frames (training seed {seed})"
    )
    layout = GloveSimulator().layout
    return fit_default_models(
        readings, angles, groups, info, layout, seed=seed, progress=progress, config=config, normalised=normalised
    )


def _cmd_glove_eval(args) -> int:
    from .data import TRAIN_USERS
    from .evaluation import EvaluationConfig, evaluate_glove_models
    from .model import load_glove_model

    if args.users > TRAIN_USERS.start:
        raise InputError(
            f"--users: at most {TRAIN_USERS.start} users: users {TRAIN_USERS.start}-{TRAIN_USERS.stop - 1} "
            "trained the shipped models"
        )
    result = evaluate_glove_models(
        EvaluationConfig(users=tuple(range(args.users)), wears_per_user=args.wears, seed=args.seed),
        normalised=args.normalised,
        layout=load_glove_model(args.model, 44) if args.model else None,
        ridge=load_glove_model(args.ridge, 44) if args.ridge else None,
        drift_tracking=not args.no_drift_tracking,
        progress=not args.quiet,
    )
    print(result.format())
    return 0


def add_commands(subparsers) -> None:
    """Register ``train-glove`` and ``evaluate-glove`` on an argparse ``subparsers``."""
    p = subparsers.add_parser("train-glove", help="train the glove models on simulated users (needs torch)")
    p.add_argument(
        "-o",
        "--output",
        help="layout model to write (.npz; default: the package's shipped normalised model, or with --raw its default one); "
        "the ridge baseline goes beside it as <name>_ridge.npz",
    )
    p.add_argument("--users", type=positive_int, default=100, help="training users, from user 100 on (default 100)")
    p.add_argument("--wears", type=positive_int, default=4, help="fresh wearings per user (default 4)")
    p.add_argument("--minutes", type=positive_float, default=3.0, help="minutes per wearing (default 3)")
    p.add_argument("--epochs", type=positive_int, default=10, help="training epochs of the layout network (default 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--data",
        metavar="DIR",
        help="train on the wearings prepared by glove-dataset in DIR (--users, --wears and --minutes are then the data's)",
    )
    p.add_argument(
        "--raw",
        action="store_true",
        help="train on raw readings (default: per-wear normalised readings, each wearing by its own; "
        "see docs/fusion.md); without -o, writes the package's default models (raw) instead of its normalised ones",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(run=_cmd_train_glove)

    p = subparsers.add_parser("evaluate-glove", help="glove-only error after self-calibration on unseen simulated users")
    p.add_argument("--users", type=positive_int, default=6, help="unseen users 0..N-1 (default 6)")
    p.add_argument("--wears", type=positive_int, default=1, help="fresh wearings per user (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--model", help="layout model file (default: the shipped one)")
    p.add_argument("--ridge", help="ridge model file (default: the shipped one)")
    p.add_argument(
        "--normalised",
        action="store_true",
        help="the shipped models on per-wear normalised readings (default: the ones on raw readings)",
    )
    p.add_argument(
        "--no-drift-tracking",
        action="store_true",
        help="calibrate and test on the raw readings (no drift tracking of the sensors)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_cmd_glove_eval)


def main(argv=None) -> int:
    """Run the glove subcommands on their own (``python -m handfusion.sensors.glove.cli``)."""
    parser = argparse.ArgumentParser(prog="handfusion-glove", description="The glove estimator's commands.")
    add_commands(parser.add_subparsers(dest="command", required=True))
    from ...arguments import run_command  # the command line's one mapping of errors to messages and exit codes

    return run_command(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
