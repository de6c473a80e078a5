"""Glove self-calibration on unseen simulated users: uncalibrated, calibrated and oracle error.

For the ridge baseline and the layout network shipped in the package, those on raw readings
and those on per-wear normalised readings: per-DOF angle MAE (degrees)
on a later window of the same wearing, the ratios against the targets of issue 5 (calibrated
<= 1.3 x oracle, <= 0.5 x uncalibrated), the same without drift tracking, the error versus
calibration time (0-120 s of depth labels) and batched inference speed on one core.  Last, the
per-wear normalised models (the tracker's default) against issue 26's targets: calibrated <= 1.2 x
their oracle and <= 0.5 x the uncalibrated glove, the shipped raw model reading the same wearings
with nothing adapted to them (the label-free normalisation is a step of the calibration there).
Never asserts.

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
    import math

    from handfusion.sensors.glove.evaluation import EvaluationConfig, evaluate_glove_models

    config = EvaluationConfig(users=tuple(range(args.users)), wears_per_user=args.wears, seed=args.seed)
    # The shipped models on raw readings, then on per-wear normalised readings (the tracker's default);
    # the same seed simulates the same wearings for both.
    results = {}
    for normalised, title in (
        (False, "raw readings (GloveModel.default())"),
        (True, "per-wear normalised readings (GloveModel.default(normalised=True))"),
    ):
        results[normalised] = evaluate_glove_models(config, normalised=normalised, drift_tracking=not args.no_drift_tracking)
        print(("\n" if normalised else "") + f"== the shipped models on {title} ==")
        print(results[normalised].format())
    raw = {m.name: m for m in results[False].models}
    print("\nissue 26, the normalised models (uncalibrated: the raw model on the same wearings, nothing adapted to them):")
    for m in results[True].models:
        uncalibrated = raw[m.name].uncalibrated.mean()
        to_oracle, to_uncalibrated = m.calibrated.mean() / m.oracle.mean(), m.calibrated.mean() / uncalibrated
        print(
            f"  {m.name}: calibrated {math.degrees(m.calibrated.mean()):.2f} deg; / oracle {math.degrees(m.oracle.mean()):.2f}"
            f" = {to_oracle:.3f} (target <= 1.2: {'met' if to_oracle <= 1.2 else 'NOT met'}); / uncalibrated "
            f"{math.degrees(uncalibrated):.2f} = {to_uncalibrated:.3f} (target <= 0.5: {'met' if to_uncalibrated <= 0.5 else 'NOT met'})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
