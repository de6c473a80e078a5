"""The ``handfusion`` command line.

Errors in what the user gave (files, values) end in a one-line message and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
import time

EXIT_INPUT_ERROR = 2


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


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


def _cmd_demo(args) -> int:
    print("handfusion demo: the supplement's Table 1 reproduced on simulated hands")
    print("(fixed-plane vs dynamic-plane angle extraction from joints regressed off the finger planes)\n")
    return _cmd_table1(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="handfusion", description="Self-calibrating multi-sensor 3D hand tracking.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("angles", help="joint angles (radians) from H_D joints (.npy or .csv, mm)")
    p.add_argument("joints", help="(N, 21, 3) joints in mm: .npy, or .csv with 63 columns per row")
    p.add_argument("-o", "--output", required=True, help="output CSV: a header of DOF names, one row per frame")
    p.add_argument("--method", choices=("fixed", "dynamic"), default="fixed")
    p.add_argument("--hand", choices=("right", "left"), default="right")
    p.set_defaults(run=_cmd_angles)

    for name, run, text in (
        ("table1", _cmd_table1, "reproduce the supplement's Table 1 on seeded simulated sequences"),
        ("demo", _cmd_demo, "run the main demonstration on the embedded default"),
    ):
        p = sub.add_parser(name, help=text)
        p.add_argument("--sequences", type=_positive_int, default=8, help="number of seeded sequences (default 8)")
        p.add_argument("--frames", type=_positive_int, default=900, help="frames per sequence at 30 Hz (default 900)")
        p.add_argument("--seed", type=int, default=0)
        p.set_defaults(run=run)
    return parser


def main(argv=None) -> int:
    from .io.joint_files import InputError

    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except InputError as exc:
        print(f"handfusion {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT_ERROR


if __name__ == "__main__":
    sys.exit(main())
