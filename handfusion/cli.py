"""The ``handfusion`` command line.

Errors in what the user gave (files, values) end in a one-line message and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .arguments import (
    EXIT_INPUT_ERROR,
    non_negative_int,
    positive_float,
    positive_int,
    resolution,
)
from .io.joint_files import InputError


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
    from .eval.angle_table import SUPPLEMENT_JOINTS, reproduce_table1

    start = time.perf_counter()
    off_plane, isotropic = reproduce_table1(args.sequences, args.frames, args.seed)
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
    print(f"\n({time.perf_counter() - start:.1f} s; seed {args.seed})")
    return 0


def _cmd_simulate(args) -> int:
    from .sim.depth import CameraIntrinsics
    from .sim.scenarios import DEFAULT_SCENARIO, Scenario
    from .sim.session import SessionConfig, simulate_session

    scenario = Scenario.from_argument(args.scenario or DEFAULT_SCENARIO, args.duration)
    width, height = args.resolution
    config = SessionConfig(
        duration_s=scenario.duration_s, scenario=scenario, seed=args.seed, user=args.user, side=args.side,
        intrinsics=CameraIntrinsics.sr300_like(width, height),
    )  # fmt: skip
    start = time.perf_counter()
    path = simulate_session(config, args.output, progress=not args.quiet)
    elapsed = time.perf_counter() - start
    periods = ", ".join(f"{p.kind} {p.end_s - p.start_s:.1f} s" for p in scenario.periods)
    print(f"{path}: {config.duration_s:.1f} s session (user {args.user}, {args.side} hand, seed {args.seed}; {periods})")
    print(f"simulated in {elapsed:.1f} s ({config.duration_s / elapsed:.1f}x real time)")
    return 0


def _cmd_info(args) -> int:
    from .io.recording import describe, read_recording

    print(describe(read_recording(args.session)))
    return 0


def _cmd_glove_benchmark(args) -> int:
    import json

    from .eval.glove_benchmark import format_results, results_json, run_benchmark

    results = run_benchmark(args.data_dir, args.calibration_seconds)
    print(format_results(results, args.calibration_seconds))
    if args.json:
        try:
            Path(args.json).write_text(json.dumps(results_json(results), indent=1))
        except OSError as exc:
            raise InputError(f"{args.json}: cannot write ({exc.strerror})") from None
        print(f"-> {args.json}")
    return 0


def _cmd_demo(args) -> int:
    import numpy as np

    from .io.recording import read_recording
    from .sim.scenarios import PERIOD_KINDS
    from .sim.session import SessionConfig, simulate_session

    print("handfusion demo, part 1: the supplement's Table 1 reproduced on simulated hands")
    print("(fixed-plane vs dynamic-plane angle extraction from joints regressed off the finger planes)\n")
    _cmd_table1(args)

    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "demo_session.mcap"
    print(f"\nhandfusion demo, part 2: a {args.duration:.0f} s simulated session of the wearable -> {path}")
    start = time.perf_counter()
    simulate_session(SessionConfig(duration_s=args.duration, seed=args.seed), path, progress=True)
    elapsed = time.perf_counter() - start
    rec = read_recording(path)
    truth, depth = rec["truth/depth"], rec["depth"]["depth"]
    period = truth["period"][:, 0]
    print(f"simulated and written in {elapsed:.1f} s ({args.duration / elapsed:.1f}x real time), {path.stat().st_size / 1e6:.1f} MB")
    for name, stream in rec.streams.items():
        print(f"  {name:<15}{len(stream):>6} samples at {stream.rate_hz:6.1f} Hz")
    print(f"\n  {'period':<17}{'frames':>7}{'joints visible':>16}{'depth pixels':>13}")
    for k, kind in enumerate(PERIOD_KINDS):
        sel = period == k
        if sel.any():
            pixels = (depth[sel] > 0).sum(axis=(1, 2)).mean()
            print(f"  {kind:<17}{sel.sum():>7}{truth['visibility'][sel].mean():>15.0%}{pixels:>13.0f}")
    glove = rec["glove"]["readings"]
    gyro = rec["imu/hand"]["gyro"]
    print(f"\n  glove: {glove.shape[1]} sensors, {glove.min():.1f}-{glove.max():.1f} pF; "
          f"hand IMU gyro RMS {np.degrees(np.sqrt((gyro ** 2).mean())):.1f} deg/s")
    print(f"  inspect it with: handfusion info {path}")
    _demo_estimators(rec)
    return 0


def _demo_estimators(rec) -> None:
    """Part 3: the camera and glove estimators on the demo session; the glove calibrates from the camera."""
    import numpy as np

    from . import conventions as cv
    from .eval.angle_table import off_plane_noise
    from .hand.angles import angles_from_joints
    from .hand.kinematics import forward_kinematics
    from .sensors.depth.estimator import DepthPoseEstimator
    from .sensors.glove.calibration import GloveCalibrator
    from .sensors.glove.model import GloveModel
    from .sim.scenarios import PERIOD_KINDS
    from .sim.users import User

    print("\nhandfusion demo, part 3: the depth estimator and the glove estimator on that session")
    start = time.perf_counter()
    depth = DepthPoseEstimator.default().estimate_recording(rec, progress=True)
    truth = rec["truth/depth"]
    period = truth["period"][:, 0]
    err = np.linalg.norm(depth.joints - truth["joints"], axis=-1)  # NaN where no hand was found
    print(f"  depth estimator: {len(depth.hand_found)} frames in {time.perf_counter() - start:.1f} s")
    print(f"  {'period':<17}{'hand found':>11}{'MPJPE mm':>10}{'confidence':>12}")
    for k, kind in enumerate(PERIOD_KINDS):
        sel = period == k
        if sel.any():
            found = sel & depth.hand_found
            mpjpe = f"{np.nanmean(err[found]):10.1f}" if found.any() else f"{'-':>10}"
            print(f"  {kind:<17}{depth.hand_found[sel].mean():>10.0%}{mpjpe}{depth.confidence[sel].mean():>12.2f}")

    # Glove: calibrate on confident depth frames of the first visible period (labels by the fixed-plane
    # method), then compare glove-only angle errors in every period against the simulator's truth.
    model = User.from_dict(rec.metadata["user"]).hand_model()
    glove = rec["glove"]
    readings, t_glove = glove["readings"], glove.timestamps
    true_angles = rec["truth/glove"]["dofs"][:, cv.ARTICULATION]
    first_visible = next(p for p in rec.metadata["scenario"]["periods"] if p["kind"] == "visible")
    labelled = (truth.timestamps < first_visible["end_s"]) & depth.hand_found
    labels = angles_from_joints(np.where(labelled[:, None, None], depth.joints, 0.0), "fixed", model)[:, cv.ARTICULATION]
    # A DOF's label is as confident as the less confident joint of its phalange.
    chain_conf = depth.confidence[:, cv.FINGER_CHAINS]
    phalange_conf = np.minimum(chain_conf[:, :, :-1], chain_conf[:, :, 1:])  # (n, 5, 3)
    dof_conf = np.zeros((len(labels), cv.N_DOF))
    dof_conf[:, cv.FLEXION] = phalange_conf
    dof_conf[:, cv.ABDUCTION] = phalange_conf[:, :, 0]
    nearest = np.clip(np.searchsorted(t_glove, truth.timestamps), 0, len(t_glove) - 1)
    base = GloveModel.default()
    from_estimator = GloveCalibrator(base)
    from_estimator.update(readings[nearest[labelled]], labels[labelled], dof_conf[labelled][:, cv.ARTICULATION], refit=True)
    # The same frames labelled as a depth network at its 10 mm target would: truth moved off the
    # finger planes (4-8 mm) plus 2 mm noise, then the fixed-plane method.
    visible = (truth.timestamps < first_visible["end_s"]) & truth["visibility"].all(axis=1)
    kin_normals = forward_kinematics(truth["dofs"], model).rotations[:, cv.FINGER_PHALANGES[:, 0]][..., 0]
    target_joints = off_plane_noise(truth["joints"], kin_normals, np.random.default_rng(0))
    target_labels = angles_from_joints(target_joints, "fixed", model)[:, cv.ARTICULATION]
    from_target = GloveCalibrator(base)
    from_target.update(readings[nearest[visible]], target_labels[visible], refit=True)
    estimates = {
        "uncalibrated": base.predict(readings).angles,
        "from this depth model": from_estimator.predict(readings).angles,
        "from 10 mm-class labels": from_target.predict(readings).angles,
    }
    glove_period = truth["period"][np.clip(np.searchsorted(truth.timestamps, t_glove), 0, len(period) - 1), 0]
    print(f"\n  glove-only angle error (deg) against the truth; calibrated on the first {first_visible['end_s']:.0f} s "
          f"({labelled.sum()} depth frames):")
    print(f"  {'period':<17}" + "".join(f"{name:>25}" for name in estimates))
    for k, kind in enumerate(PERIOD_KINDS):
        sel = glove_period == k
        if sel.any():
            print(f"  {kind:<17}" + "".join(f"{np.degrees(np.abs(a[sel] - true_angles[sel]).mean()):>25.2f}" for a in estimates.values()))
    print("  (labels from the shipped depth model, 12-17 mm MPJPE, are biased: calibrating on them does not help yet —"
          "\n   the depth model's accuracy target is what makes self-calibration pay off; see the issue notes)")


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
    p.add_argument("--scenario", help="visible, partly_occluded, fully_occluded, out_of_view, holding_object, mixed (default) or a JSON file")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--user", type=non_negative_int, default=0, help="simulated user (hand and arm shape), default 0")
    p.add_argument("--side", choices=("right", "left"), default="right")
    p.add_argument("--resolution", type=resolution, default=(320, 240), help="depth image WxH (default 320x240; same field of view)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_cmd_simulate)

    p = sub.add_parser("glove-benchmark", help="self-calibration on real smart-textile glove recordings")
    p.add_argument("data_dir", help="folder of subjectK/randomN_{l,r}.csv recordings")
    p.add_argument("--calibration-seconds", type=positive_float, default=20.0)
    p.add_argument("--json", help="write the results as JSON here")
    p.set_defaults(run=_cmd_glove_benchmark)

    p = sub.add_parser("info", help="streams, rates, durations and metadata of a recording")
    p.add_argument("session")
    p.set_defaults(run=_cmd_info)

    from .sensors.depth.cli import add_commands as add_depth_commands
    from .sensors.glove.cli import add_commands as add_glove_commands
    from .sensors.imu.cli import add_commands as add_imu_commands

    add_depth_commands(sub)
    add_glove_commands(sub)
    add_imu_commands(sub)

    for name, run, text in (
        ("table1", _cmd_table1, "reproduce the supplement's Table 1 on seeded simulated sequences"),
        ("demo", _cmd_demo, "run the main demonstration on the embedded default"),
    ):
        p = sub.add_parser(name, help=text)
        p.add_argument("--sequences", type=positive_int, default=8, help="number of seeded sequences (default 8)")
        p.add_argument("--frames", type=positive_int, default=900, help="frames per sequence at 30 Hz (default 900)")
        p.add_argument("--seed", type=int, default=0)
        if name == "demo":
            p.add_argument("--duration", type=positive_float, default=60.0, help="simulated session, s (default 60)")
            p.add_argument("-o", "--output", default="out", help="folder for the demo's files (default ./out)")
        p.set_defaults(run=run)
    return parser


def main(argv=None) -> int:
    from .io.recording import RecordingError
    from .sim.scenarios import ScenarioError

    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (InputError, RecordingError, ScenarioError) as exc:
        print(f"handfusion {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT_ERROR
    except BrokenPipeError:  # the reader of our output went away (e.g. `| head`)
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
