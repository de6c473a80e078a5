"""A real IMU's noise from BROAD's rest phases, beside the simulated IMU's, by the same Allan deviation.

Each BROAD trial starts with 22-48 s at rest.  Per trial and axis, over its rest phase (2 s trimmed
at each end): the overlapping Allan deviation of the gyro and accelerometer at a few averaging
times, the white-noise density read off it at 0.1 s (``sigma(tau) sqrt(tau)`` on the -1/2 slope),
its floor (bias instability is that floor over 0.664) and the turn-on bias (the gyro's mean at rest;
the rms over trials is what a fresh power-on is off by).  The simulated IMU (``handfusion.sim.imu``,
its default noise) lying still for 40 s at 100 Hz is analysed alike, as the baseline.  Never asserts.

    python benchmarks/imu_noise_broad.py [DIR]     # DIR: BROAD-format trials (default ../shared/data/broad)
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

TAUS_S = (0.01, 0.1, 1.0, 3.0, 10.0)


def allan_deviation(rate, fs: float, taus=TAUS_S) -> np.ndarray:
    """``(len(taus),)``: the overlapping Allan deviation of rate samples ``rate (n,)`` at ``fs`` Hz (NaN
    where the record is shorter than two averaging times).  (allantools computes the same, but it
    brings Sphinx with it.)"""
    angle = np.cumsum(np.asarray(rate, float)) / fs
    out = []
    for tau in taus:
        m = int(round(tau * fs))
        if m < 1 or 2 * m >= len(angle):
            out.append(math.nan)
            continue
        d = angle[2 * m :] - 2.0 * angle[m:-m] + angle[: -2 * m]
        out.append(math.sqrt(np.mean(d * d) / (2.0 * tau * tau)))
    return np.array(out)


def analyse(rests) -> dict:
    """``rests``: ``[(fs, gyro (n, 3) rad/s, accel (n, 3) m/s^2)]`` -> the figures (deg/s, ug)."""
    gyro_adev = np.array([[allan_deviation(g[:, i] - g[:, i].mean(), fs) for i in range(3)] for fs, g, _ in rests])
    accel_adev = np.array([[allan_deviation(a[:, i] - a[:, i].mean(), fs) for i in range(3)] for fs, _, a in rests])
    bias = np.degrees([g.mean(axis=0) for _, g, _ in rests])
    g, a = np.degrees(np.nanmedian(gyro_adev, axis=(0, 1))), np.nanmedian(accel_adev, axis=(0, 1)) / 9.80665 * 1e6
    k = TAUS_S.index(0.1)
    return {"gyro_adev_deg_s": g, "accel_adev_ug": a, "gyro_density_deg_s_rthz": g[k] * math.sqrt(0.1),
            "accel_density_ug_rthz": a[k] * math.sqrt(0.1), "gyro_floor_deg_s": np.nanmin(g), "accel_floor_ug": np.nanmin(a),
            "turn_on_bias_rms_deg_s": np.sqrt(np.mean(bias**2, axis=0))}  # fmt: skip


def broad_rests(directory) -> list:
    from handfusion.io.broad import load_trial

    rests = []
    for path in sorted(Path(directory).glob("*.hdf5")):
        trial = load_trial(path)
        first = int(np.argmax(trial.movement))
        keep = slice(int(2 * trial.rate_hz), first - int(2 * trial.rate_hz))
        rests.append((trial.rate_hz, trial.gyro[keep], trial.accel[keep]))
    return rests


def simulated_rests(count: int = 12, seconds: float = 40.0, rate: float = 100.0) -> list:
    from handfusion.sim.imu import ImuNoise, simulate_imu

    t = np.arange(int(seconds * rate)) / rate
    level = np.tile(np.diag([1.0, -1.0, -1.0]), (len(t), 1, 1))  # flat, z up (camera y is down)
    out = []
    for seed in range(count):
        s = simulate_imu(t, level, np.zeros((len(t), 3)), np.random.default_rng(seed), ImuNoise())
        out.append((rate, s.gyro, s.accel))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory", nargs="?", default=str(Path(__file__).resolve().parents[2] / "shared" / "data" / "broad"))
    args = parser.parse_args(argv)
    results = {"BROAD rest phases": analyse(broad_rests(args.directory)), "simulated IMU at rest": analyse(simulated_rests())}
    print(f"Allan deviation at tau = {', '.join(f'{t:g}' for t in TAUS_S)} s (median over trials and axes)")
    for name, r in results.items():
        print(f"{name}:")
        print(f"  gyro  {' '.join(f'{v:8.5f}' for v in r['gyro_adev_deg_s'])} deg/s; density {r['gyro_density_deg_s_rthz']:.4f} "
              f"deg/s/rtHz, floor {r['gyro_floor_deg_s']:.4f} deg/s (bias instability <= {r['gyro_floor_deg_s'] / 0.664:.4f})")
        print(f"  accel {' '.join(f'{v:8.1f}' for v in r['accel_adev_ug'])} ug; density {r['accel_density_ug_rthz']:.0f} ug/rtHz, "
              f"floor {r['accel_floor_ug']:.0f} ug")
        print(f"  gyro turn-on bias, rms over {'trials' if 'BROAD' in name else 'power-ons'}: "
              f"{' / '.join(f'{v:.3f}' for v in r['turn_on_bias_rms_deg_s'])} deg/s (x / y / z)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
