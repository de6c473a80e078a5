"""What the simulated glove fitted to the smart-textile one is measured against: the figures of
``docs/simulator.md`` ("Fitted to the real glove"), on the real recordings or, the same way, on the
sessions of ``benchmark-glove --simulated``.  Never asserts.

Every recording of a hand carries the same joint trajectory, and a subject's recordings are one
wear, so recording k against recording 1 gives each frame twice (noise, drift) and subject k
against subject 1 a wear change on the same poses (gain, rest level, what no per-sensor affine
explains).  Per subject pair, on recording 1 of each:

* common gain: the median over sensors of the swing ratio (p2-p98 range); its log sd over the
  subjects (ddof 1); per sensor: the log sd over sensors of the ratio about it, noise included,
  and of the ratio of the readings' sd on the sensors whose noise is under 2 % of their range;
* rest level (each sensor's 2nd percentile L): ``L_k - P = g_k (L_1 - P)`` with a pivot ``P`` per
  sensor fitted over the three subjects; what the gain leaves, sd over sensors in % of the level;
  ``(L - P) / P`` and ``(L - P) / range`` (simulated: also with ``P`` the glove's ``C0`` after
  cross-talk, its true pivot);
* non-affine excess: the residual of a per-sensor affine of subject 1's readings, less what the two
  recordings' noise gives, in % of the range (signed square root of the median excess variance);
* noise: sd of (recording k - recording 1) / sqrt 2, in % of each sensor's range (median over sensors,
  mean over subjects); drift: its linear trend over the recording, in % of the range.

And what the benchmark's calibration window (its first 20 s) holds of the recording's motion, from
the joint labels alone (:class:`~handfusion.eval.glove_benchmark.WindowMotion`: the error of each
channel normalised by the window and read back through the whole recording, in units of the
channels' sd; the window's range over the recording's), per hand; with ``--motion-draws N``, its
spread over the motion of the seeds 0 .. N-1 (one simulated session each).

    PYTHONPATH=. python benchmarks/glove_textile_fit.py [DIR]              # ../shared/data/smarttextileglove
    PYTHONPATH=. python benchmarks/glove_textile_fit.py --simulated 0 1 2 3 4
    PYTHONPATH=. python benchmarks/glove_textile_fit.py --motion-draws 40
"""

from __future__ import annotations

import argparse

import numpy as np

from handfusion.eval.glove_benchmark import WindowMotion, simulated_dataset
from handfusion.io.smarttextile import load_dataset


def _sensors(recording) -> np.ndarray:
    return recording.sensors[recording.complete_rows()]


def _swing(x):
    return np.percentile(x, 98, axis=0) - np.percentile(x, 2, axis=0)


def _noise_and_drift(recordings):
    """Per sensor: median noise sd (pF) and every recording pair's drift (pF) over recording 1's length."""
    first = _sensors(recordings[0])
    noise, drift = [], []
    for r in recordings[1:]:
        other = _sensors(r)
        m = min(len(first), len(other))
        d = other[:m] - first[:m]
        t = np.arange(m, dtype=float)
        slope, icpt = np.polyfit(t, d, 1)
        drift.append(np.abs(slope) * (m - 1))
        noise.append((d - (slope * t[:, None] + icpt)).std(axis=0) / np.sqrt(2.0))
    return np.median(noise, axis=0), np.array(drift)


def hand_figures(recordings_by_subject, pivot=None) -> dict:
    """The figures of one hand; ``recordings_by_subject``: per subject its recordings (one wear)."""
    firsts = [_sensors(recs[0]) for recs in recordings_by_subject]
    n = min(len(x) for x in firsts)
    firsts = [x[:n] for x in firsts]
    swings = [_swing(x) for x in firsts]
    levels = [np.percentile(x, 2, axis=0) for x in firsts]
    gains = np.array([np.median(s / swings[0]) for s in swings])
    per_sensor = [np.std(np.log(s / swings[0] / g)) for s, g in zip(swings[1:], gains[1:])]
    quiet = _noise_and_drift(recordings_by_subject[0])[0] < 0.02 * swings[0]
    sds = [np.log(x[:, quiet].std(axis=0) / firsts[0][:, quiet].std(axis=0)) for x in firsts[1:]]
    per_sensor_quiet = [np.std(v - np.median(v)) for v in sds]
    if pivot is None:  # least squares over the subjects: L_k - g_k L_1 = P (1 - g_k)
        a = 1.0 - gains[1:]
        pivot = sum(ak * (levels[k + 1] - gains[k + 1] * levels[0]) for k, ak in enumerate(a)) / np.dot(a, a)
    left = [((lk - pivot) - g * (levels[0] - pivot)) / levels[0] for lk, g in zip(levels[1:], gains[1:])]
    noise, drift, excess = [], [], []
    for recs, x, s in zip(recordings_by_subject, firsts, swings):
        sd, d = _noise_and_drift(recs)
        noise.append(np.median(sd / s))
        drift.append(d / s)
        if x is not firsts[0]:
            sd1 = _noise_and_drift(recordings_by_subject[0])[0]
            var = []
            for i in range(x.shape[1]):
                slope, icpt = np.polyfit(firsts[0][:, i], x[:, i], 1)
                res = x[:, i] - (slope * firsts[0][:, i] + icpt)
                var.append((res.var() - slope**2 * sd1[i] ** 2 - sd[i] ** 2) / s[i] ** 2)
            med = np.median(var)
            excess.append(np.sign(med) * np.sqrt(abs(med)))
    drift = np.concatenate(drift)
    return {
        "gains": gains,
        "log_sd": float(np.std(np.log(gains), ddof=1)),
        "per_sensor": per_sensor,
        "per_sensor_quiet": (per_sensor_quiet, int(quiet.sum())),
        "left_over": [float(np.std(v)) for v in left],
        "above_pivot": [float(np.median((lk - pivot) / pivot)) for lk in levels],
        "above_pivot_range": [float(np.median((lk - pivot) / s)) for lk, s in zip(levels, swings)],
        "excess": excess,
        "noise": float(np.mean(noise)),
        "drift": (float(np.median(drift)), float(np.percentile(drift, 95))),
    }


def report(label: str, f: dict) -> str:
    pct = lambda v: " ".join(f"{100 * x:.2f}" for x in v)  # noqa: E731
    return "\n".join(
        [
            f"{label}: gains {' '.join(f'{g:.3f}' for g in f['gains'])}, log sd {f['log_sd']:.3f}; "
            f"per sensor about them {' '.join(f'{x:.3f}' for x in f['per_sensor'])}; readings' sd on the "
            f"{f['per_sensor_quiet'][1]} quiet sensors {' '.join(f'{x:.3f}' for x in f['per_sensor_quiet'][0])}",
            f"  rest level left by the gain {pct(f['left_over'])} % of the level; above the pivot "
            f"{' '.join(f'{100 * x:.1f}' for x in f['above_pivot'])} % of it, "
            f"{' '.join(f'{x:.2f}' for x in f['above_pivot_range'])} of the range",
            f"  non-affine excess {pct(f['excess'])} % of the range; noise {100 * f['noise']:.2f} % of the range; "
            f"drift over a recording median {100 * f['drift'][0]:.2f} %, 95th percentile {100 * f['drift'][1]:.2f} %",
        ]
    )


def window_report(label: str, recordings, calibration_s: float = 20.0) -> str:
    """The window-motion figures of each subject's recording 1 (one line)."""
    w = [WindowMotion.of(recs[0], calibration_s) for recs in recordings]
    return (
        f"  {label}: the first {calibration_s:g} s alone cost the normalisation "
        + " ".join(f"{x.error / x.joint_sd:.3f}" for x in w)
        + " of the channels' sd; their range "
        + " ".join(f"{x.common_range:.3f}" for x in w)
        + " of the recording's, which alone costs "
        + " ".join(f"{x.common_error / x.joint_sd:.3f}" for x in w)
    )


def motion_draws(n: int, calibration_s: float = 20.0) -> str:
    """The window-motion figures over the motion of seeds 0 .. n-1 (median, 5th and 95th percentile)."""
    w = [
        WindowMotion.of(simulated_dataset(subjects=1, recordings=1, seed=s)["simulated1"]["right"][0], calibration_s)
        for s in range(n)
    ]
    rows = [
        f"simulated motion, seeds 0-{n - 1}, the first {calibration_s:g} s against the session (median [5th, 95th percentile]):"
    ]
    for name, v in (
        ("cost to the normalisation, of the channels' sd", [x.error / x.joint_sd for x in w]),
        ("the window's range over the session's", [x.common_range for x in w]),
        ("that common range alone, of the channels' sd", [x.common_error / x.joint_sd for x in w]),
    ):
        rows.append(f"  {name}: {np.median(v):.3f} [{np.percentile(v, 5):.3f}, {np.percentile(v, 95):.3f}]")
    return "\n".join(rows)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("data_dir", nargs="?", default="../shared/data/smarttextileglove")
    parser.add_argument("--simulated", type=int, nargs="*", metavar="SEED", help="the simulated sessions of these seeds")
    parser.add_argument("--motion-draws", type=int, metavar="N", help="the calibration window's motion over N simulated draws")
    args = parser.parse_args(argv)
    if args.motion_draws:
        print(motion_draws(args.motion_draws))
        return
    if args.simulated is None:
        dataset = load_dataset(args.data_dir)
        for hand in ("right", "left"):
            subjects = [s for s in dataset if dataset[s][hand]]
            print(report(f"real {hand}", hand_figures([dataset[s][hand] for s in subjects])))
            print(window_report("calibration window", [dataset[s][hand] for s in subjects]))
        return
    from handfusion.sim.glove import GloveSimulator

    glove = GloveSimulator.smart_textile()
    c0 = glove.cross_talk_matrix @ glove.rest_capacitance_pf
    for seed in args.simulated:
        dataset = simulated_dataset(seed=seed)
        recordings = [dataset[s]["right"] for s in dataset]
        print(report(f"simulated seed {seed}", hand_figures(recordings)))
        print(window_report("calibration window", recordings))
        true = hand_figures(recordings, c0)
        print(
            f"  with C0 as the pivot: rest level left by the gain {' '.join(f'{100 * x:.2f}' for x in true['left_over'])} %, "
            f"above it {' '.join(f'{100 * x:.1f}' for x in true['above_pivot'])} % of it"
        )


if __name__ == "__main__":
    main()
