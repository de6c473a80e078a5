"""Speed of the sphere-mesh model fit on one CPU thread: the depth estimator with and without it.

Prints figures; it never asserts on time.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_model_fit.py [--frames 200]

Frames: held-out simulated test frames (users 0-19, 320x240, 300-700 mm) and, when present, the
real SR305 frames in ``../shared/data/sr305_depth`` (640x480).  Measured in the same run, per frame:

* ``tracking``: :meth:`~handfusion.sensors.depth.estimator.DepthPoseEstimator.estimate` with the
  previous pose as prior (simulated frames: the same frame's pose from scratch, a hand held
  still; SR305: the previous frame of the sequence), unrefined (``fit_model=False``) and refined;
* ``from scratch``: no prior, unrefined and refined;
* the fit's own stages (observing the hand, the iterations);
* the ratios of refined to unrefined, which a loaded host distorts less than the times.

Each line gives the wall-clock time per frame (the estimator's own ``timings``) and, in brackets,
the process's CPU time per frame, which a host loaded by other jobs inflates far less.
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__":
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[_var] = "1"

import argparse
import platform
import time
from pathlib import Path

import numpy as np

try:
    import handfusion  # noqa: F401
except ImportError:  # run from a checkout without PYTHONPATH or an install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _stats(ms) -> str:
    ms = np.asarray(ms, float)
    return f"mean {ms.mean():6.2f} ms   p99 {np.percentile(ms, 99):6.2f} ms   ({len(ms)} frames)"


def _run(est, frames, label):
    """frames: list of (counts, intrinsics, unit, previous-index or None)."""
    out = {}
    for fit in (False, True):
        track, scratch, observe, iterate = [], [], [], []
        cpu = {}
        poses = []
        c0 = time.process_time()
        for counts, intr, unit, _prev in frames:  # from scratch first: the priors of tracking
            p = est.estimate(counts, intr, unit, fit_model=fit)
            poses.append(p)
            scratch.append(p.timings["total"])
        cpu["scratch"] = 1e3 * (time.process_time() - c0) / len(frames)
        c0 = time.process_time()
        for k, (counts, intr, unit, prev) in enumerate(frames):
            prior = poses[k if prev is None else prev]
            p = est.estimate(counts, intr, unit, prior, fit_model=fit)
            track.append(p.timings["total"])
            if p.fit is not None:
                observe.append(p.fit.timings["observe"])
                iterate.append(p.fit.timings["fit"])
        cpu["track"] = 1e3 * (time.process_time() - c0) / len(frames)
        out[fit] = (track, scratch, observe, iterate, cpu)
    print(f"\n{label}")
    for fit in (False, True):
        track, scratch, observe, iterate, cpu = out[fit]
        name = "refined  " if fit else "unrefined"
        print(f"  tracking      {name}  {_stats(track)}   [CPU {cpu['track']:.2f} ms]")
        print(f"  from scratch  {name}  {_stats(scratch)}   [CPU {cpu['scratch']:.2f} ms]")
    (t0, s0, *_, c0), (t1, s1, *_, c1) = out[False], out[True]
    print(
        f"  refined / unrefined: tracking {np.mean(t1) / np.mean(t0):.2f}x [CPU {c1['track'] / c0['track']:.2f}x], "
        f"from scratch {np.mean(s1) / np.mean(s0):.2f}x [CPU {c1['scratch'] / c0['scratch']:.2f}x]"
    )
    _, _, observe, iterate, _ = out[True]
    if observe:
        print(f"  fit stages: observe the hand mean {np.mean(observe):.2f} ms, iterations mean {np.mean(iterate):.2f} ms")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    args = parser.parse_args(argv)

    from handfusion.sensors.depth.estimator import DepthPoseEstimator
    from handfusion.sensors.depth.files import SR305_INTRINSICS, read_depth_png
    from handfusion.sensors.depth.synth import SceneConfig, frame_rng, synth_frame

    est = DepthPoseEstimator.default()
    print(
        f"handfusion model-fit benchmark: one thread ({platform.processor() or platform.machine()}), "
        f"network run by {est.backend}, fit {est.fit_config.iterations} iterations, <= {est.fit_config.max_points} points"
    )
    synth = [synth_frame(frame_rng(4242, i), SceneConfig.test()) for i in range(args.frames)]
    frames = [(f.depth, f.intrinsics, f.intrinsics.depth_unit_mm, None) for f in synth]
    for counts, intr, unit, _ in frames[:3]:  # warm up (compiled kernels)
        est.estimate(counts, intr, unit, fit_model=True)
    _run(est, frames, f"simulated test frames ({len(frames)}, 320x240)")
    root = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "sr305_depth"
    seqs = sorted(d for d in root.glob("*") if d.is_dir()) if root.is_dir() else []
    real = []
    for d in seqs:
        pngs = sorted(d.glob("*.png"), key=lambda p: int(p.stem) if p.stem.isdigit() else 0)
        for k, p in enumerate(pngs):
            real.append((read_depth_png(p), SR305_INTRINSICS, 0.125, len(real) - 1 if k else None))
    if real:
        _run(est, real, f"real SR305 frames ({len(real)}, 640x480, tracking along each sequence)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
