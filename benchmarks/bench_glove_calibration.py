"""Glove self-calibration on unseen simulated users: uncalibrated, calibrated and oracle error.

For the ridge baseline and the layout network shipped in the package, those on raw readings
and those on per-wear normalised readings: per-DOF angle MAE (degrees)
on a later window of the same wearing, the ratios against the targets of issue 5 (calibrated
<= 1.3 x oracle, <= 0.5 x uncalibrated), the same without drift tracking, the error versus
calibration time (0-120 s of depth labels) and batched inference speed on one core.  Never asserts.

    python benchmarks/bench_glove_calibration.py [--users 6] [--wears 1] [--seed 0] [--no-drift-tracking]
"""

from __future__ import annotations

import os

if __name__ == "__main__":
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[_var] = "1"

import argparse


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--users", type=int, default=6, help="unseen users 0..N-1 (default 6; at most 100)")
    parser.add_argument("--wears", type=int, default=1, help="fresh wearings per user (default 1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--model", help="layout model file (default: the shipped one)")
    parser.add_argument("--ridge", help="ridge model file (default: the shipped one)")
    parser.add_argument("--no-drift-tracking", action="store_true", help="calibrate and test on the raw readings")
    args = parser.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

    from handfusion.sensors.glove.cli import main as glove_main

    common = ["evaluate-glove", "--users", str(args.users), "--wears", str(args.wears), "--seed", str(args.seed)]
    common += ["--no-drift-tracking"] if args.no_drift_tracking else []
    if args.model or args.ridge:
        return glove_main(
            [*common, *(["--model", args.model] if args.model else []), *(["--ridge", args.ridge] if args.ridge else [])]
        )
    # The shipped models: on raw readings, then on per-wear normalised readings (the tracker's default).
    print("== the shipped models on raw readings (GloveModel.default()) ==")
    code = glove_main(common)
    print("\n== the shipped models on per-wear normalised readings (GloveModel.default(normalised=True)) ==")
    return code or glove_main([*common, "--normalised"])


if __name__ == "__main__":
    raise SystemExit(main())
