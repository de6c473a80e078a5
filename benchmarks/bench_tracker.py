"""Speed of the fusion tracker on a recorded session, its ticks on one CPU thread: real-time factor and latency.

Prints figures; it never asserts on time.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_tracker.py [--duration 60] [--session S.mcap] [--one-core]
        [--glove-model default|raw|normalised]

Three runs over the same simulated session (mixed scenario; glove 60 Hz, IMUs 100 Hz, depth 30 Hz):

* **live, everything on**: samples pushed one stream packet at a time in time order, as devices
  deliver them — the depth network on every frame, the glove model, the AHRS, fusion and the
  online calibration.  Latency of a sample = wall time of the push that completed its tick(s),
  i.e. what a live application waits after the last sample of a tick arrives.
* **batch reprocessing**: the same recording through :func:`~handfusion.fusion.batch.track_recording`
  with the depth poses of the live run given (a re-run after a change to fusion or calibration),
  fused poses only (``keep_modalities=False``: no per-modality poses for evaluation).
* **baseline, same run**: the depth network alone over the session's frames (the tracker cannot
  be faster than that); the ratio says what fusion and calibration add.

In both tracker runs the heavy calibration fits (glove refit, arm chain) run in the tracker's worker
process (:mod:`handfusion.fusion.background`), on the machine's second core; ``--one-core`` pins this
process and that worker to one CPU, so that the fits take their time from the ticks.

Targets (issue "The fusion tracker"): live >= 2x real time, p99 latency <= 33 ms, batch >= 10x.
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__":
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[_var] = "1"

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

try:
    import handfusion  # noqa: F401
except ImportError:  # run from a checkout without PYTHONPATH or an install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from handfusion.camera import intrinsics_from_metadata
from handfusion.fusion.batch import track_recording
from handfusion.fusion.options import TrackerOptions
from handfusion.fusion.tracker import Tracker
from handfusion.io.recording import read_recording
from handfusion.sensors.depth.estimator import DepthPoseEstimator
from handfusion.sensors.glove.model import GloveModel
from handfusion.sim.session import SessionConfig, simulate_session


def _packets(rec):
    """(t, stream, index) for every glove and depth sample and every IMU sample, in time order."""
    events = []
    for name in ("glove", "depth", "imu/hand", "imu/forearm", "imu/upper_arm"):
        for i, t in enumerate(rec[name].timestamps):
            events.append((float(t), name, i))
    events.sort(key=lambda e: e[0])
    return events


def live_run(rec, estimator, glove_model=None):
    import torch

    torch.set_num_threads(1)
    tracker = Tracker.for_recording(rec, depth_estimator=estimator, glove_model=glove_model)
    depth = rec["depth"]["depth"]
    glove = rec["glove"]["readings"]
    imu = {s: rec[f"imu/{s}"] for s in ("hand", "forearm", "upper_arm")}
    latencies, poses, taken = [], [], []
    tracker.keep_depth_poses()
    start = time.perf_counter()
    for t, name, i in _packets(rec):
        t0 = time.perf_counter()
        if name == "glove":
            out = tracker.push_glove(t, glove[i])
        elif name == "depth":
            out = tracker.push_depth(t, depth[i])
            taken.append(tracker.depth_frames_taken - 1)  # estimated when its tick comes
        else:
            s = imu[name[4:]]
            out = tracker.push_imu(name[4:], t, s["gyro"][i], s["accel"][i], s["mag"][i])
        if out:
            latencies.append(1e3 * (time.perf_counter() - t0))
            poses += out
    poses += tracker.finish()
    return time.perf_counter() - start, np.array(latencies), len(poses), tracker.kept_depth_poses(taken)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="simulated session length, s (default 60)")
    parser.add_argument("--session", help="an existing recording instead of simulating one")
    parser.add_argument("--one-core", action="store_true", help="pin everything, the fit worker included, to one CPU")
    parser.add_argument(
        "--glove-model",
        choices=("default", "raw", "normalised"),
        default="default",
        help="the tracker's glove model: its default, or the shipped one on raw or on per-wear normalised readings",
    )
    args = parser.parse_args(argv)
    glove_model = None if args.glove_model == "default" else GloveModel.default(normalised=args.glove_model == "normalised")
    if args.one_core:  # before anything starts the worker: it inherits the affinity
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    cpus = sorted(os.sched_getaffinity(0))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(args.session) if args.session else Path(tmp) / "bench.mcap"
        if not args.session:
            simulate_session(SessionConfig(duration_s=args.duration, seed=11, user=4), path)
        rec = read_recording(path)
        span = float(rec["glove"].timestamps[-1] - rec["glove"].timestamps[0])
        estimator = DepthPoseEstimator.default()
        print(
            f"handfusion tracker benchmark: {span:.0f} s session ({path.name}), {platform.processor() or platform.machine()}, "
            f"ticks on one thread, calibration fits in a worker process; CPUs {cpus}; glove model: {args.glove_model}\n"
        )

        start = time.perf_counter()
        intr = intrinsics_from_metadata(rec.metadata)
        estimator.estimate_batch(rec["depth"]["depth"], intr, intr.depth_unit_mm)
        network_s = time.perf_counter() - start

        live_s, latency, n_poses, depth_poses = live_run(rec, estimator, glove_model)
        start = time.perf_counter()
        track_recording(rec, depth_poses=depth_poses, options=TrackerOptions(keep_modalities=False), glove_model=glove_model)
        batch_s = time.perf_counter() - start

    print(f"{'run':<44}{'wall s':>8}{'x real time':>13}")
    print(f"{'depth network alone (baseline, 30 Hz)':<44}{network_s:>8.1f}{span / network_s:>13.1f}")
    print(f"{'live: everything on, one packet at a time':<44}{live_s:>8.1f}{span / live_s:>13.1f}   (target >= 2)")
    print(f"{'batch reprocessing (depth poses given)':<44}{batch_s:>8.1f}{span / batch_s:>13.1f}   (target >= 10)")
    print(f"\nlive: {n_poses} fused poses at 60 Hz; fusion and calibration add {live_s / network_s:.2f}x the network's time")
    print(
        f"latency of the push that completes a tick: mean {latency.mean():.1f} ms, median {np.median(latency):.1f} ms, "
        f"p99 {np.percentile(latency, 99):.1f} ms, max {latency.max():.0f} ms   (target p99 <= 33 ms)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
