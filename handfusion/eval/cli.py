"""``handfusion evaluate``, ``handfusion evaluate-depth`` and ``handfusion benchmark-imu``: register with :func:`add_commands`."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..arguments import positive_int
from ..errors import ExitCode, InputError
from ..scale.cli import add_cluster_arguments
from ..sensors.depth.cli import WEIGHTS_HELP, weights_argument


def evaluate_piece(path: str, progress: bool = False, depth_cache: str | None = None, glove_model: str | None = None) -> tuple:
    """One recording evaluated (a worker's task): ``(SessionResult, seconds)``; ``depth_cache`` a
    :class:`~.depth_cache.DepthPoseCache` folder, or None for none; ``glove_model`` a glove model
    file for the tracker (None: the shipped one)."""
    from ..sensors.glove.model import load_glove_model
    from .depth_cache import DepthPoseCache
    from .sessions import evaluate_recording

    start = time.perf_counter()
    cache = DepthPoseCache(depth_cache) if depth_cache is not None else None
    model = load_glove_model(glove_model_file(glove_model)) if glove_model is not None else None
    result = evaluate_recording(path, progress=progress, depth_cache=cache, glove_model=model)
    return result, time.perf_counter() - start


def glove_model_file(value: str) -> Path:
    """``--glove-model``: a shipped model's name (``normalised``, the tracker's default; ``raw``) or a file."""
    from ..sensors.glove.model import DEFAULT_MODEL_PATH, NORMALISED_MODEL_PATH

    return {"raw": DEFAULT_MODEL_PATH, "normalised": NORMALISED_MODEL_PATH}.get(value, Path(value))


#: What a failed recording is when it is the input's fault (exit code 2, as for one recording).
_INPUT_ERRORS = (FileNotFoundError, ValueError, KeyError)


def _cmd_evaluate(args) -> int:
    from functools import partial

    from ..memory import release_freed_memory
    from ..scale.runner import PiecesFailed, run_pieces
    from .depth_cache import default_folder
    from .sessions import (
        default_benchmark,
        format_calibration,
        format_motion_targets,
        format_summary,
        motion_sessions,
        session_paths,
        summarise,
        write_json,
    )

    if args.glove_model:
        from ..sensors.glove.model import load_glove_model

        load_glove_model(glove_model_file(args.glove_model))  # a bad file is named before any session is simulated
    if args.target is None:
        what = "the default benchmark" if args.scenario == "benchmark" else f"the {args.scenario} benchmark"
        print(f"simulating {what} into {args.benchmark_dir} (reused when already there)")
        paths = default_benchmark(args.benchmark_dir, progress=not args.quiet, scenario=args.scenario)
    else:
        paths = session_paths(args.target)
    if args.motion:
        shoulders = ("recorded", "fixed") if args.motion_shoulder == "both" else (args.motion_shoulder,)
        print(f"simulating real motion from {args.motion} into {args.benchmark_dir} (reused when already there)")
        paths += motion_sessions(args.motion, args.benchmark_dir, shoulders, progress=not args.quiet)
    workers = 1 if args.serial else args.workers
    serial = args.scheduler is None and (workers == 1 or len(paths) == 1)

    def report(name, value):
        # What received it (the transfer's buffers) goes back to the system before the next result
        # comes: the results of every recording are held here until the summary.
        release_freed_memory()
        result, seconds = value
        duration = float(result.track.timestamps[-1] - result.track.timestamps[0]) if len(result.track) else 0.0
        _write(f"{name}: {len(result.track)} ticks ({duration:.0f} s) tracked in {seconds:.1f} s")

    pieces = {path.name: str(path) for path in paths}
    failed = {}
    try:
        cache = None if args.no_depth_cache else str(args.depth_cache or default_folder())
        run = run_pieces(
            pieces,
            partial(evaluate_piece, progress=serial and not args.quiet, depth_cache=cache, glove_model=args.glove_model),
            scheduler=args.scheduler,
            workers=workers,
            retries=args.retries,
            progress=not args.quiet and not serial,
            on_result=report,
            desc="recordings",
        )
    except PiecesFailed as exc:
        run, failed = exc.run, exc.run.errors
        print(f"handfusion evaluate: error: {exc}", file=sys.stderr)
    # Bad recordings end as one bad recording does; anything else is a failure of the run.
    code = ExitCode.OK
    if failed:
        code = ExitCode.USAGE if all(isinstance(e, _INPUT_ERRORS) for e in failed.values()) else ExitCode.FAILED
    results = [result for result, _ in run.results.values()]
    if not results:
        return code
    if len(paths) > 1:
        print(f"{len(results)} recordings tracked in {run.seconds:.1f} s ({run.where})")
    # Sessions of real motion are reported beside the synthetic ones, not pooled with them.
    real = [r for r in results if r.motion is not None]
    synthetic = [r for r in results if r.motion is None]
    summary = summarise(synthetic or real)
    motion = {r.name: {**summarise([r]), "motion": r.motion} for r in real}
    if motion:
        summary["motion_sessions"] = motion
    if failed:
        summary["failed"] = run.failed
    # The files first: a reader that stops reading (`| head`) must not cost them.
    written = []
    if args.json:
        written.append(f"wrote {write_json(summary, args.json)}")
    if args.report:
        from .report import write_report
        from .sessions import report_sessions

        index = write_report(args.report, report_sessions(results), summary)
        written.append(f"report: open {Path(index).resolve()} in a browser")
    print()
    print(format_summary(summary))
    print("self-calibration against the simulated users:")
    print(format_calibration(summary))
    for name, m in motion.items():
        if synthetic:  # else the table above is this session's
            print(f"\nreal motion, {name}:")
            print(format_summary(m))
            print(format_calibration(m))
    if motion:
        print("\nreal-motion sessions against the targets:")
    for name, m in motion.items():
        print(format_motion_targets(name, m, m["motion"]))
    for line in written:
        print(line)
    if failed:
        print(
            f"{len(failed)} of {len(paths)} recordings failed (named above); the summary is of the other {len(results)}",
            file=sys.stderr,
        )
    return code


def _cmd_evaluate_depth(args) -> int:
    from .depth_benchmark import run_eval_command

    return run_eval_command(args)


def _cmd_imu_benchmark(args) -> int:
    import json

    from ..io.broad import load_trial, trial_paths
    from .imu_benchmark import BENCHMARK_METHODS, DEFAULT_BENCHMARK_METHOD, format_results, results_json, score_trial

    trials = []
    for path in trial_paths(args.data_dir):
        try:
            trials.append(load_trial(path))
        except InputError as exc:  # one bad trial is named and left out; the others are scored
            print(f"handfusion benchmark-imu: skipped: {exc}", file=sys.stderr)
    if not trials:
        raise InputError(f"{args.data_dir}: no usable BROAD trial")
    named = args.method or DEFAULT_BENCHMARK_METHOD
    methods = [named] + [m for m in BENCHMARK_METHODS if m != named and not args.method]
    results = {m: [score_trial(trial, m) for trial in trials] for m in methods}
    print(format_results(results))
    if args.json:
        try:
            Path(args.json).write_text(json.dumps(results_json(named, results[named]), indent=1))
        except OSError as exc:
            raise InputError(f"{args.json}: cannot write ({exc.strerror})") from None
        print(f"-> {args.json}")
    return 0


def _write(text: str) -> None:
    """A line that does not break a progress bar."""
    from tqdm import tqdm

    tqdm.write(text)
    sys.stdout.flush()


def add_commands(subparsers) -> None:
    """Register ``evaluate``, ``evaluate-depth`` and ``benchmark-imu`` on an argparse ``subparsers``."""
    p = subparsers.add_parser("evaluate", help="depth, glove, glove+IMU and fused poses against a simulated session's truth")
    p.add_argument("target", nargs="?", help="a simulated session (.mcap) or a folder of them (default: the default benchmark)")
    p.add_argument(
        "--scenario",
        choices=("benchmark", "redon"),
        default="benchmark",
        help="without a target: the default benchmark, or 'redon' (the glove taken off and put on again after 60 s "
        "visible, then 20 s visible and 15 s fully occluded; the periods after it are scored as <kind>_redon)",
    )
    p.add_argument("--json", help="write the per-scenario comparison here")
    p.add_argument("--report", help="folder for figures and an HTML summary")
    p.add_argument("--benchmark-dir", default="benchmark_sessions", help="where the default benchmark's sessions are kept")
    p.add_argument(
        "--depth-cache",
        metavar="DIR",
        help="where the depth estimates of each recording are kept, so a re-run "
        "skips the network while the recording and the network stay the same (default: ~/.cache/handfusion/depth_poses)",
    )
    p.add_argument("--no-depth-cache", action="store_true", help="estimate every depth frame afresh and keep nothing")
    p.add_argument(
        "--motion",
        metavar="FILE.tsv",
        help="also a session driven by this real marker recording (Qualisys TSV), "
        "simulated into --benchmark-dir and reported beside the others",
    )
    p.add_argument(
        "--motion-shoulder",
        choices=("recorded", "fixed", "both"),
        default="both",
        help="with --motion: the arm "
        "hanging from the recorded wrist (the trunk moving as recorded), from the mean shoulder, or one session of each",
    )
    p.add_argument(
        "--glove-model",
        metavar="FILE.npz",
        help="the tracker's glove model: a layout model from train-glove, or 'raw' (the shipped model on raw "
        "readings; default: the shipped one on per-wear normalised readings, as the tracker's)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_cluster_arguments(p)
    # Finding the sessions reads their recordings and metadata, which raise ValueError and KeyError where they are not ours.
    p.set_defaults(run=_cmd_evaluate, input_errors=(ValueError, KeyError))

    p = subparsers.add_parser("evaluate-depth", help="accuracy and confidence on held-out simulated users")
    p.add_argument("--frames", type=positive_int, default=500, help="test frames (default 500)")
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--weights", type=weights_argument, help=WEIGHTS_HELP)
    p.add_argument(
        "--cameras",
        choices=("sr305", "random"),
        default="sr305",
        help="the test set: sr305 (SR300-like 320x240, 300-700 mm, the default) or random (randomised "
        "real cameras, 0.2-2 m, egocentric and third person, held objects)",
    )
    p.add_argument("--no-fit", action="store_true", help="the network's joints as they are (no sphere-mesh fit to the depth)")
    p.set_defaults(run=_cmd_evaluate_depth, input_errors=(ValueError,))

    from .imu_benchmark import BENCHMARK_METHODS

    p = subparsers.add_parser("benchmark-imu", help="every AHRS side by side on BROAD-format real IMU trials (HDF5)")
    p.add_argument("data_dir", help="folder of BROAD-format trials (*.hdf5)")
    p.add_argument(
        "--method",
        choices=tuple(BENCHMARK_METHODS),
        help="run this one only (default: all; the JSON is the tracker's AHRS, 'handfusion')",
    )
    p.add_argument("--json", help="write the per-trial and per-group errors of the method (the default or the one named) here")
    p.set_defaults(run=_cmd_imu_benchmark)
