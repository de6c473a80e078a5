"""Speed of the sphere-mesh model fit on one CPU thread: the depth estimator with and without it.

Prints figures; it never asserts on time.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_model_fit.py [--frames 200] [--variants warm,fewer,early]
    PYTHONPATH=. .venv/bin/python benchmarks/bench_model_fit.py --parts [--frames 40]

Frames: held-out simulated test frames (users 0-19, 320x240, 300-700 mm), a simulated session's
depth stream (30 Hz, the hand moving, ``--session-frames``) and, when present, the real SR305 frames
in ``../shared/data/sr305_depth`` (640x480).  Measured in the same run, per frame:

* ``tracking``: :meth:`~handfusion.sensors.depth.estimator.DepthPoseEstimator.estimate` with the
  previous pose as prior (simulated test frames: the same frame's pose from scratch, a hand held
  still; SR305: the previous frame's pose from scratch; the session: the previous frame's
  tracked pose), unrefined (``fit_model=False``) and refined; where the prior found no hand the
  frame is searched from scratch, so the line adds the p99 over the frames with a found prior;
* ``from scratch``: no prior, unrefined and refined (two passes: the crop re-centred on the first
  pass's palm, as ``estimate-depth`` runs a frame);
* ``search``: from scratch with the fit in one pass (``refine=False``), as the tracker searches for
  a lost hand (it re-crops the found hand at the next frame anyway);
* the estimator's stages from scratch with the fit (its ``timings``: localisation, crops, network
  passes, voting, confidence, refiner, fit, total; a stage a frame skips counts 0 there);
* the fit's own stages (observing the hand, the iterations) and its mean number of steps;
* ``--variants``: tracking refined again with other fit settings beside the default, the settings
  taking turns on every frame (each its own track) so that the host's load falls on all alike:
  ``warm``
  (:attr:`~handfusion.sensors.depth.model_fit.FitConfig.warm_start`: the previous fit as the start
  where the network agrees with it), ``fewer`` (320 points there, ``agreed_max_points``),
  ``early`` (an early stop, ``min_decrease=0.003``);
* on the session, the joint error against its ground truth (MPJPE over found frames, PCK@20 with
  misses) of each run, so that a faster setting's cost in accuracy shows beside its time;
* the ratios of refined to unrefined, which a loaded host distorts less than the times, and the
  host's load average (``os.getloadavg``) at the start and the end.

Before each set the objects alive are frozen out of Python's collector (``gc.freeze``): a full
collection over the harness's frames and kept poses takes about 0.1 s and otherwise falls on
whichever frame it happens to interrupt.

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
import gc
import platform
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

try:
    import handfusion  # noqa: F401
except ImportError:  # run from a checkout without PYTHONPATH or an install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

#: The fit settings ``--variants`` names, as changes to the estimator's FitConfig.
VARIANTS = {
    "warm": {"warm_start": True},
    "early": {"min_decrease": 0.003},
    "fewer": {"agreed_max_points": 320},
}


def _stats(ms, held=None) -> str:
    """Mean and p99; with ``held`` (per frame: the prior had found the hand) also the p99 over those
    frames alone (the others search the frame from scratch)."""
    ms = np.asarray(ms, float)
    out = f"mean {ms.mean():6.2f} ms   p99 {np.percentile(ms, 99):6.2f} ms   ({len(ms)} frames)"
    held = None if held is None else np.asarray(held, bool)
    if held is not None and held.any() and not held.all():
        out += f"   p99 {np.percentile(ms[held], 99):6.2f} ms of the {held.sum()} with a found prior"
    return out


def _load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def _accuracy(poses, truth) -> str:
    err = np.array(
        [np.linalg.norm(p.joints - t, axis=1) if p.hand_found else np.full(len(t), np.inf) for p, t in zip(poses, truth)]
    )
    found = np.isfinite(err[:, 0])
    mpjpe = err[found].mean() if found.any() else float("nan")
    return f"   MPJPE {mpjpe:.2f} mm, PCK@20 {np.mean(err < 20.0):.3f}, found {found.sum()}/{len(poses)}"


def _tracking(est, frames, scratch_poses, fit, chained):
    """Tracking along ``frames``, each frame's prior the previous frame's tracked pose (``chained``)
    or its pose from scratch: ``(times, CPU ms per frame, observe, iterate, steps, warm, points, poses,
    held)`` (``held``: the prior had found the hand)."""
    track, observe, iterate, steps, warm, points, poses, held = [], [], [], [], [], [], [], []
    c0 = time.process_time()
    for k, (counts, intr, unit, prev) in enumerate(frames):
        prior = scratch_poses[k] if prev is None else (poses if chained else scratch_poses)[prev]
        p = est.estimate(counts, intr, unit, prior, fit_model=fit)
        held.append(bool(prior.hand_found))
        poses.append(p)
        track.append(p.timings["total"])
        if p.fit is not None:
            observe.append(p.fit.timings["observe"])
            iterate.append(p.fit.timings["fit"])
            steps.append(p.fit.iterations)
            warm.append(p.fit.warm)
            points.append(p.fit.n_points)
    cpu = 1e3 * (time.process_time() - c0) / len(frames)
    return track, cpu, observe, iterate, steps, warm, points, poses, held


def _run(est, frames, label, variants=(), truth=None, chained=False):
    """frames: list of (counts, intrinsics, unit, previous-index or None: tracking takes the same
    frame's pose from scratch); ``chained``: tracking takes the previous frame's tracked pose, else
    its pose from scratch."""
    out = {}
    base_config = est.fit_config
    # The harness's own objects (frames, a simulated session, the poses kept) are moved out of the
    # collector's reach: a full collection of them takes 0.1 s, which would land on one frame's time.
    gc.collect()
    gc.freeze()
    for fit in (False, True):
        scratch, poses = [], []
        c0 = time.process_time()
        for counts, intr, unit, _prev in frames:  # from scratch first: the priors of held-still tracking
            p = est.estimate(counts, intr, unit, fit_model=fit)
            poses.append(p)
            scratch.append(p.timings["total"])
        cpu_scratch = 1e3 * (time.process_time() - c0) / len(frames)
        out[fit] = (scratch, cpu_scratch, poses, _tracking(est, frames, poses, fit, chained))
    # The tracker's search of a lost hand: from scratch in one pass (it re-crops at the next frame).
    search, search_poses = [], []
    c0 = time.process_time()
    for counts, intr, unit, _prev in frames:
        p = est.estimate(counts, intr, unit, fit_model=True, refine=False)
        search_poses.append(p)
        search.append(p.timings["total"])
    cpu_search = 1e3 * (time.process_time() - c0) / len(frames)
    runs = (
        _interleaved(
            est,
            frames,
            out[True][2],
            {"default": base_config, **{n: replace(base_config, **VARIANTS[n]) for n in variants}},
            chained,
        )
        if variants
        else {}
    )
    print(f"\n{label}")
    for fit in (False, True):
        scratch, cpu_scratch, _, (track, cpu_track, *_rest, poses, held) = out[fit]
        name = "refined  " if fit else "unrefined"
        print(f"  tracking      {name}  {_stats(track, held)}   [CPU {cpu_track:.2f} ms]")
        if truth is not None:
            print(_accuracy(poses, truth))
        print(f"  from scratch  {name}  {_stats(scratch)}   [CPU {cpu_scratch:.2f} ms]")
        if truth is not None:
            print(_accuracy(out[fit][2], truth))
    print(f"  search        refined    {_stats(search)}   [CPU {cpu_search:.2f} ms]   (one pass: the tracker's lost-hand search)")
    if truth is not None:
        print(_accuracy(search_poses, truth))
    (s0, cs0, _, (t0, ct0, *_)), (s1, cs1, _, (t1, ct1, *_)) = out[False], out[True]
    print(
        f"  refined / unrefined: tracking {np.mean(t1) / np.mean(t0):.2f}x [CPU {ct1 / ct0:.2f}x], "
        f"from scratch {np.mean(s1) / np.mean(s0):.2f}x [CPU {cs1 / cs0:.2f}x]"
    )
    stages = {}
    for p in out[True][2]:  # the estimator's own stage times, from scratch with the fit
        for name, ms in p.timings.items():
            stages[name] = stages.get(name, 0.0) + ms / len(frames)
    print("  from scratch refined, per stage (wall, mean ms): " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))
    _, _, observe, iterate, steps, _, _, _, _ = out[True][3]
    if observe:
        print(
            f"  fit stages: observe the hand mean {np.mean(observe):.2f} ms, iterations mean {np.mean(iterate):.2f} ms "
            f"({np.mean(steps):.2f} steps)"
        )
    if runs:
        print("  tracking refined, the fit's settings interleaved frame by frame (each its own track):")
        ref = runs["default"]
        for name, run in runs.items():
            print(
                f"    {name:9s}  {_stats(run['ms'], run['held'])}   [CPU {run['cpu']:.2f} ms]   "
                f"{np.mean(run['ms']) / np.mean(ref['ms']):.3f}x default [CPU {run['cpu'] / ref['cpu']:.3f}x]; "
                f"fit {np.mean(run['fit_ms']):.2f} ms, {np.mean(run['steps']):.2f} steps, "
                f"warm {100 * np.mean(run['warm']):.0f} %, {np.mean(run['points']):.0f} points"
            )
            if truth is not None:
                print("  " + _accuracy(run["poses"], truth))


def _interleaved(est, frames, scratch_poses, configs: dict, chained: bool) -> dict:
    """Tracking refined along ``frames`` under each of ``configs`` (name -> FitConfig), the configs
    taking turns on every frame, so that a host's load falls on all of them alike."""
    runs = {
        n: {"ms": [], "cpu": 0.0, "fit_ms": [], "steps": [], "warm": [], "points": [], "poses": [], "held": []} for n in configs
    }
    base = est.fit_config
    try:
        for k, (counts, intr, unit, prev) in enumerate(frames):
            for name, config in configs.items():
                run = runs[name]
                prior = scratch_poses[k] if prev is None else (run["poses"] if chained else scratch_poses)[prev]
                est.fit_config = config
                c0 = time.process_time()
                p = est.estimate(counts, intr, unit, prior, fit_model=True)
                run["cpu"] += time.process_time() - c0
                run["ms"].append(p.timings["total"])
                run["held"].append(bool(prior.hand_found))
                run["poses"].append(p)
                if p.fit is not None:
                    run["fit_ms"].append(p.timings["fit"])
                    run["steps"].append(p.fit.iterations)
                    run["warm"].append(p.fit.warm)
                    run["points"].append(p.fit.n_points)
    finally:
        est.fit_config = base
    for run in runs.values():
        run["cpu"] = 1e3 * run["cpu"] / len(frames)
    return runs


def _session(n_frames: int, seed: int = 3):
    """A simulated session's depth frames (the hand visible and moving, 30 Hz) and true joints."""
    from handfusion.camera import intrinsics_from_metadata
    from handfusion.io.recording.reader import read_recording
    from handfusion.sim.scenarios import Scenario
    from handfusion.sim.session import SessionConfig, simulate_session

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "session.mcap"
        duration = n_frames / 30.0
        simulate_session(SessionConfig(duration, Scenario.from_name("visible", duration), seed, user=23), path)
        rec = read_recording(path)
        intr = intrinsics_from_metadata(rec.metadata)
        depth = np.asarray(rec["depth"]["depth"])
        truth = np.asarray(rec["truth/depth"]["joints"])
    frames = [(depth[k], intr, intr.depth_unit_mm, k - 1 if k else None) for k in range(len(depth))]
    return frames, truth


def _parts(est, n_frames: int, rounds: int = 15) -> int:
    """CPU time of pieces against their numpy forms, the two taking turns ``rounds`` times (a loaded
    host's spells fall on both): the fit's residuals (``residuals`` against ``residuals_reference``,
    over the fits of tracking ``n_frames`` simulated frames), the frame's preparation and the
    confidence's window median."""
    import warnings

    import handfusion.sensors.depth.estimator as estimator_module
    import handfusion.sensors.depth.fit_energy as fe
    import handfusion.sensors.depth.model_fit as mf
    from handfusion.sensors.depth.confidence import _row_nanmedian
    from handfusion.sensors.depth.files import SR305_INTRINSICS
    from handfusion.sensors.depth.prepare import prepare_frame
    from handfusion.sensors.depth.synth import SceneConfig, frame_rng, synth_frame

    print(f"handfusion model-fit benchmark, parts: {_load()}")
    tracked, fit = [], mf.fit_hand_model
    frames = [synth_frame(frame_rng(4242, i), SceneConfig.test()) for i in range(n_frames)]
    for f in frames:  # each frame's tracking fit, its prior the pose from scratch
        p = est.estimate(f.depth, f.intrinsics, fit_model=True)
        estimator_module.fit_hand_model = lambda *a, **k: tracked.append((a, k)) or fit(*a, **k)
        try:
            est.estimate(f.depth, f.intrinsics, previous=p, fit_model=True)
        finally:
            estimator_module.fit_hand_model = fit
    rng = np.random.default_rng(0)
    window = rng.uniform(300.0, 700.0, (21, 25))
    window[rng.random(window.shape) < 0.3] = np.nan
    sr = rng.integers(1000, 8000, SR305_INTRINSICS.shape).astype(np.uint16)

    def nanmedian():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            np.nanmedian(window, axis=1)

    def fits(residuals):
        def run():
            mf.residuals = residuals
            try:
                for a, k in tracked:
                    fit(*a, **k)
            finally:
                mf.residuals = fe.residuals

        return run

    pieces = {
        "a tracking fit, compiled residuals": (fits(fe.residuals), len(tracked)),
        "a tracking fit, numpy residuals": (fits(fe.residuals_reference), len(tracked)),
        "preparing a 320x240 frame": (lambda: prepare_frame(frames[0].depth, frames[0].intrinsics, None), 1),
        "preparing a 640x480 frame": (lambda: prepare_frame(sr, SR305_INTRINSICS, 0.125), 1),
        "window median, np.nanmedian (21x25)": (nanmedian, 1),
        "window median, sorted rows (21x25)": (lambda: _row_nanmedian(window), 1),
    }
    times = {name: [] for name in pieces}
    for _ in range(rounds):
        for name, (fn, per) in pieces.items():
            repeat = 1 if per > 1 else 200
            c0 = time.process_time()
            for _ in range(repeat):
                fn()
            times[name].append(1e3 * (time.process_time() - c0) / (repeat * per))
    for name, t in times.items():
        print(f"  {name:38s} CPU median {np.median(t):7.4f} ms   min {np.min(t):7.4f} ms   ({rounds} rounds)")
    print(_load())
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--session-frames", type=int, default=150, help="simulated session frames (0: none)")
    parser.add_argument("--variants", default="", help=f"comma-separated, of {', '.join(VARIANTS)}")
    parser.add_argument(
        "--parts",
        action="store_true",
        help="only time the fit's compiled residuals and the frame's preparation against their numpy forms",
    )
    args = parser.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        parser.error(f"--variants: unknown {', '.join(unknown)} (known: {', '.join(VARIANTS)})")

    from handfusion.sensors.depth.estimator import DepthPoseEstimator
    from handfusion.sensors.depth.files import SR305_INTRINSICS, read_depth_png
    from handfusion.sensors.depth.synth import SceneConfig, frame_rng, synth_frame

    est = DepthPoseEstimator.default()
    if args.parts:
        return _parts(est, max(args.frames, 10))
    print(
        f"handfusion model-fit benchmark: one thread ({platform.processor() or platform.machine()}), "
        f"network run by {est.backend}, fit {est.fit_config.iterations} iterations, <= {est.fit_config.max_points} points; "
        f"{_load()}"
    )
    synth = [synth_frame(frame_rng(4242, i), SceneConfig.test()) for i in range(args.frames)]
    frames = [(f.depth, f.intrinsics, f.intrinsics.depth_unit_mm, None) for f in synth]
    for counts, intr, unit, _ in frames[:3]:  # warm up (compiled kernels)
        est.estimate(counts, intr, unit, fit_model=True)
    _run(est, frames, f"simulated test frames ({len(frames)}, 320x240, tracking a hand held still)", variants)
    if args.session_frames > 0:
        session, truth = _session(args.session_frames)
        _run(
            est,
            session,
            f"simulated session ({len(session)} frames, 30 Hz, 320x240, tracking a moving hand)",
            variants,
            truth,
            True,
        )
    root = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "sr305_depth"
    seqs = sorted(d for d in root.glob("*") if d.is_dir()) if root.is_dir() else []
    real = []
    for d in seqs:
        pngs = sorted(d.glob("*.png"), key=lambda p: int(p.stem) if p.stem.isdigit() else 0)
        for k, p in enumerate(pngs):
            real.append((read_depth_png(p), SR305_INTRINSICS, 0.125, len(real) - 1 if k else None))
    if real:
        _run(est, real, f"real SR305 frames ({len(real)}, 640x480, tracking along each sequence)", variants)
    print(f"\n{_load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
