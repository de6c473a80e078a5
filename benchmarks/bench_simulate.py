"""Speed of a whole simulated session on one core: all sensors simulated and written.

Prints the real-time factor of a 60 s session (glove 60 Hz, three IMUs at 100 Hz, depth 30 Hz at
320x240 with ground truth), the share of each stage, and the file size.  Never asserts on time.

    python benchmarks/bench_simulate.py [--duration 60]
"""

from __future__ import annotations

import os

if __name__ == "__main__":
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[_var] = "1"

import argparse
import cProfile
import pstats
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    args = parser.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

    from handfusion.sim.session import SessionConfig, simulate_session

    with tempfile.TemporaryDirectory() as tmp:
        simulate_session(SessionConfig(duration_s=1.0), Path(tmp) / "warm.mcap")  # compile the renderer
        path = Path(tmp) / "session.mcap"
        config = SessionConfig(duration_s=args.duration)
        profile = cProfile.Profile()
        start = time.perf_counter()
        profile.enable()
        simulate_session(config, path)
        profile.disable()
        elapsed = time.perf_counter() - start
        size_mb = path.stat().st_size / 1e6

    stats = pstats.Stats(profile)
    stages = {
        "depth ray casting": "render",
        "depth sensor effects": "capture",
        "joint visibility": "joint_visibility",
        "glove": "readings",
        "IMUs": "simulate_imu",
        "forward kinematics": "forward_kinematics",
        "writing": "write",
    }
    print(f"{args.duration:.0f} s simulated session (mixed scenario, 320x240 depth), one core")
    print(f"  wall time        {elapsed:8.2f} s")
    print(f"  real-time factor {args.duration / elapsed:8.1f}x   (target >= 10x; baseline: real time = 1x)")
    print(f"  file size        {size_mb:8.1f} MB")
    print("  time by stage (cumulative, may overlap):")
    for label, func in stages.items():
        total = sum(v[3] for k, v in stats.stats.items() if k[2] == func)
        print(f"    {label:<22}{total:7.2f} s  {100 * total / elapsed:5.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
