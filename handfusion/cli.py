"""The ``handfusion`` command line.

Errors in what the user gave (files, values) end in a one-line message and exit code 2; every
command's errors are mapped in one place, :func:`~.arguments.run_command`.  Exit codes: :class:`~.errors.ExitCode`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .arguments import non_negative_int, positive_float, positive_int, resolution, run_command
from .errors import InputError


def _cmd_angles(args) -> int:
    from . import conventions as cv
    from .hand.angles import angles_from_joints
    from .hand.model import default_hand
    from .io.joint_files import load_joints, write_table_csv

    joints = load_joints(args.joints)
    dofs = angles_from_joints(joints, args.method, default_hand(args.hand))
    write_table_csv(args.output, cv.ARTICULATION_NAMES, dofs[:, cv.ARTICULATION])
    print(f"{len(joints)} frames -> {args.output} ({args.method}-plane angles, {args.hand} hand, radians)")
    return 0


def _cmd_table1(args) -> int:
    from .eval.angle_table import SUPPLEMENT_JOINTS, Table1Run, reproduce_table1

    start = time.perf_counter()
    run = Table1Run.simulate(args.sequences, args.frames, args.seed)
    off_plane, isotropic = reproduce_table1(run=run)
    print(off_plane.format())
    print()
    print(isotropic.format())
    print()
    for table in (off_plane, isotropic):
        print(f"{table.title}:")
        for s, stat in ((0, "mean"), (1, "median")):
            verdict = "yes" if table.wins(s) else "no"
            print(f"  fixed plane below dynamic plane on {stat} for every flexion joint of the four fingers: {verdict}")
    print()
    print("Supplement Table 1 joints under off-plane noise:")
    print(off_plane.format(SUPPLEMENT_JOINTS))
    if args.figure:
        from .eval.figure1 import write_figure1

        print(f"\nthe supplement's Fig. 1 from these frames -> {write_figure1(run, args.figure)}")
    print(f"\n({time.perf_counter() - start:.1f} s; seed {args.seed})")
    return 0


def _cmd_simulate(args) -> int:
    from .camera import CameraIntrinsics
    from .sim.scenarios import DEFAULT_SCENARIO, RECORDED_SCENARIO, Scenario
    from .sim.session import SessionConfig, simulate_session

    duration = args.duration
    if args.motion:  # the recording sets the duration; a scenario name is spread over it
        from .sim.recorded_motion import motion_duration_s

        duration = motion_duration_s(args.motion, args.side)
    scenario = Scenario.from_argument(args.scenario or (RECORDED_SCENARIO if args.motion else DEFAULT_SCENARIO), duration)
    width, height = args.resolution
    try:
        config = SessionConfig(
            duration_s=scenario.duration_s,
            scenario=scenario,
            seed=args.seed,
            user=args.user,
            side=args.side,
            intrinsics=CameraIntrinsics.sr300_like(width, height),
            glove_redon_s=tuple(args.redon or ()),
            motion_file=args.motion,
            motion_shoulder=args.motion_shoulder,
            magnet=args.magnet,
        )
    except ValueError as exc:
        raise InputError(f"--redon: {exc}") from None
    start = time.perf_counter()
    path = simulate_session(config, args.output, progress=not args.quiet)
    elapsed = time.perf_counter() - start
    periods = ", ".join(f"{p.kind} {p.end_s - p.start_s:.1f} s" for p in scenario.periods)
    source = f"real motion from {args.motion}, " if args.motion else ""
    print(f"{path}: {config.duration_s:.1f} s session ({source}user {args.user}, {args.side} hand, seed {args.seed}; {periods})")
    print(f"simulated in {elapsed:.1f} s ({config.duration_s / elapsed:.1f}x real time)")
    return 0


def _cmd_info(args) -> int:
    from .io.recording.describe import describe
    from .io.recording.reader import read_recording

    print(describe(read_recording(args.session)))
    return 0


def _cmd_glove_benchmark(args) -> int:
    import json

    from .eval.glove_benchmark import CURVE_SECONDS, format_results, results_json, run_benchmark, simulated_dataset

    if (args.data_dir is None) == (not args.simulated):
        raise InputError("benchmark-glove needs a DATA_DIR or --simulated (not both)")
    dataset = simulated_dataset(seed=args.seed) if args.simulated else None
    results = run_benchmark(
        args.data_dir or "simulated glove", args.calibration_seconds, CURVE_SECONDS if args.curve else (), dataset, args.pools
    )
    title = {}  # the real glove's, unless simulated
    if dataset is not None:
        first = next(recs[0] for hands in dataset.values() for recs in hands.values() if recs)
        title["glove"] = (
            f"Simulated smart-textile glove ({first.sensors.shape[1]} sensors, {first.joints.shape[1]} articulation angles in rad)"
        )
    print(format_results(results, args.calibration_seconds, **title))
    if args.json:
        try:
            Path(args.json).write_text(json.dumps(results_json(results), indent=1))
        except OSError as exc:
            raise InputError(f"{args.json}: cannot write ({exc.strerror})") from None
        print(f"-> {args.json}")
    return 0


#: The demo report's caption of the supplement's Fig. 1.
FIGURE1_CAPTION = (
    "The supplement's Fig. 1 from part 1's frames: true poses (grey) rebuilt from dynamic-plane (yellow) and "
    "fixed-plane (orange) angles measured on joints off the finger planes."
)


def _cmd_demo(args) -> int:
    from .demo import run_demo

    args.figure = Path(args.output) / "report" / "figure1.png"
    return run_demo(
        args.output, args.duration, args.seed, lambda: _cmd_table1(args), figures=[(args.figure.name, FIGURE1_CAPTION)]
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="handfusion", description="Self-calibrating multi-sensor 3D hand tracking.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("angles", help="joint angles (radians) from H_D joints (.npy or .csv, mm)")
    p.add_argument("joints", help="(N, 21, 3) joints in mm: .npy, or .csv with 63 columns per row")
    p.add_argument("-o", "--output", required=True, help="output CSV: a header of DOF names, one row per frame")
    p.add_argument("--method", choices=("fixed", "dynamic"), default="fixed")
    p.add_argument("--hand", choices=("right", "left"), default="right")
    p.set_defaults(run=_cmd_angles)

    p = sub.add_parser("simulate", help="simulate a session of glove, IMUs and depth camera with ground truth")
    p.add_argument("-o", "--output", required=True, help="recording to write (.mcap)")
    p.add_argument("--duration", type=positive_float, default=60.0, help="seconds (default 60; a scenario file sets its own)")
    p.add_argument(
        "--scenario", help="visible, partly_occluded, fully_occluded, out_of_view, holding_object, mixed (default) or a JSON file"
    )
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--user", type=non_negative_int, default=0, help="simulated user (hand and arm shape), default 0")
    p.add_argument(
        "--side",
        choices=("right", "left"),
        default="right",
        help="the hand (with --motion: where the elbow marker's name does not say)",
    )
    p.add_argument(
        "--motion",
        metavar="FILE.tsv",
        help="drive the hand and arm by a real optical marker recording (Qualisys TSV; "
        "docs/simulator.md); its length sets the duration, default scenario 'recorded'",
    )
    p.add_argument(
        "--motion-shoulder",
        choices=("recorded", "fixed"),
        default="recorded",
        help="with --motion: the arm hangs "
        "from the recorded wrist, its shoulder moving as the trunk did (default), or from the mean shoulder (a seated user)",
    )
    p.add_argument(
        "--resolution", type=resolution, default=(320, 240), help="depth image WxH (default 320x240; same field of view)"
    )
    p.add_argument(
        "--redon",
        type=positive_float,
        action="append",
        metavar="S",
        help="the glove taken off and put on again at S seconds (a fresh wear; repeatable)",
    )
    p.add_argument(
        "--magnet",
        choices=("attached", "stationary"),
        help="magnetic disturbances of the hand IMU shaped like "
        "BROAD's magnet trials: a magnet riding on it or one fixed in the room (docs/simulator.md)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_cmd_simulate)

    p = sub.add_parser("benchmark-glove", help="self-calibration on real smart-textile glove recordings")
    p.add_argument("data_dir", nargs="?", help="folder of subjectK/randomN_{l,r}.csv recordings")
    p.add_argument("--simulated", action="store_true", help="the same protocol on the simulated glove fitted to the real one")
    p.add_argument("--seed", type=non_negative_int, default=0, help="of --simulated")
    p.add_argument("--calibration-seconds", type=positive_float, default=20.0)
    p.add_argument("--curve", action="store_true", help="also the calibrated RMSE after 2, 5, 10, 20 and 40 s of calibration")
    p.add_argument(
        "--pools",
        action="store_true",
        help="also the calibrated RMSE with fewer of the other subjects to train on (every pool of each size)",
    )
    p.add_argument("--json", help="write the results as JSON here")
    p.set_defaults(run=_cmd_glove_benchmark)

    p = sub.add_parser("info", help="streams, rates, durations and metadata of a recording")
    p.add_argument("session")
    p.set_defaults(run=_cmd_info)

    from .devices.cli import add_commands as add_device_commands
    from .eval.cli import add_commands as add_eval_commands
    from .live.cli import add_commands as add_live_commands
    from .scale.cli import add_commands as add_scale_commands
    from .sensors.depth.cli import add_commands as add_depth_commands
    from .sensors.glove.cli import add_commands as add_glove_commands
    from .sensors.imu.cli import add_commands as add_imu_commands
    from .viz.cli import add_commands as add_viz_commands

    add_depth_commands(sub)
    add_glove_commands(sub)
    add_imu_commands(sub)
    add_eval_commands(sub)
    add_live_commands(sub)
    add_device_commands(sub)
    add_scale_commands(sub)
    add_viz_commands(sub)

    for name, run, text in (
        ("table1", _cmd_table1, "reproduce the supplement's Table 1 on seeded simulated sequences"),
        ("demo", _cmd_demo, "run the main demonstration on the embedded default"),
    ):
        p = sub.add_parser(name, help=text)
        p.add_argument("--sequences", type=positive_int, default=8, help="number of seeded sequences (default 8)")
        p.add_argument("--frames", type=positive_int, default=900, help="frames per sequence at 30 Hz (default 900)")
        p.add_argument("--seed", type=non_negative_int, default=0)
        if name == "table1":
            p.add_argument("--figure", metavar="OUT.png", help="also draw the supplement's Fig. 1 from the same frames here")
        if name == "demo":
            p.add_argument("--duration", type=positive_float, default=90.0, help="simulated session, s (default 90)")
            p.add_argument("-o", "--output", default="out", help="folder for the demo's files (default ./out)")
        p.set_defaults(run=run)
    return parser


#: Commands renamed to one verb-noun scheme (README, "Renamed commands"): old name -> new name.
#: The old names still run, with a one-line note on stderr, until the next release.
RENAMED_COMMANDS = {
    "eval-depth": "evaluate-depth",
    "eval-real": "evaluate-real",
    "glove-calibration-eval": "evaluate-glove",
    "imu-eval": "evaluate-imu",
    "glove-benchmark": "benchmark-glove",
    "imu-benchmark": "benchmark-imu",
    "export": "export-poses",
}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in RENAMED_COMMANDS:
        old, argv[0] = argv[0], RENAMED_COMMANDS[argv[0]]
        print(f"handfusion: '{old}' is now called '{argv[0]}'; the old name goes in the next release", file=sys.stderr)
    return run_command(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
