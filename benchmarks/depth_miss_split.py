"""Why the depth estimator misses the hand on a held-out set: the localiser, the confidence, or the checks after.

Each frame of ``evaluate-depth``'s set (seed 12345) is estimated as ``evaluate-depth`` does (the
model fit included), and once more accepting the hand it kept whatever its confidence (the
candidate crops still tried in turn until one is confident).  A miss is then one of:

- no blob: the localiser found no hand-sized surface;
- localiser: the crop the estimator kept lies more than 40 mm from the true palm centre;
- confidence: the crop is on the hand (within 40 mm) but the mean confidence is below the found
  threshold;
- plausibility: a confident hand rejected later (its size).

For the confidence and localiser misses it prints what accepting them would cost (their MPJPE with
the threshold off), and how confident the network is about a crop at the true palm centre (an
oracle localiser; two passes as the estimator makes them).  The fit's E3D / E2D (label-free) of
the found and the missed frames are printed too: whether they could stand in for the confidence.

    PYTHONPATH=. python benchmarks/depth_miss_split.py [--cameras random] [--frames 100] [--weights W.pt]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from handfusion.sensors.depth.crop import palm_centre_from_joints  # noqa: E402
from handfusion.sensors.depth.estimator import DepthPoseEstimator  # noqa: E402
from handfusion.sensors.depth.runtime import weights_file  # noqa: E402
from handfusion.sensors.depth.synth.config import SceneConfig  # noqa: E402
from handfusion.sensors.depth.synth.frames import frame_rng, synth_frame  # noqa: E402

ON_HAND_MM = 40.0


def _mpjpe(joints, truth) -> float:
    return float(np.linalg.norm(joints - truth, axis=1).mean())


def frame_rows(est: DepthPoseEstimator, n: int, cameras: str, seed: int = 12345) -> list[dict]:
    scene = SceneConfig.test() if cameras == "sr305" else SceneConfig.test_random()
    finish = est._finish

    def accepting(*args, **kwargs):
        threshold, est.found_threshold = est.found_threshold, -1.0
        try:
            return finish(*args, **kwargs)
        finally:
            est.found_threshold = threshold

    rows = []
    for i in range(n):
        fr = synth_frame(frame_rng(seed, i), scene)
        pose = est.estimate(fr.depth, fr.intrinsics)
        est._finish = accepting  # the same frame, the kept hand accepted
        try:
            loose = est.estimate(fr.depth, fr.intrinsics)
        finally:
            del est._finish
        depth = fr.depth.astype(np.float32) * np.float32(fr.intrinsics.depth_unit_mm)
        oracle = est._one(depth, fr.intrinsics, fr.palm.astype(float), {})
        if oracle is not None:
            oracle = est._one(depth, fr.intrinsics, palm_centre_from_joints(oracle[0]), {}) or oracle
        row = {"found": pose.hand_found, "reason": pose.reason, "loose_found": loose.hand_found}
        if loose.hand_found:
            row["crop_mm"] = float(np.linalg.norm(loose.centre - fr.palm))
            row["mpjpe"] = _mpjpe(loose.joints, fr.joints)
            if loose.fit is not None:
                row["e3d"], row["e2d"] = float(loose.fit.e3d_mm), float(loose.fit.e2d_px)
        if oracle is not None:
            row["oracle_conf"], row["oracle_mpjpe"] = float(oracle[1].mean()), _mpjpe(oracle[0], fr.joints)
        rows.append(row)
    return rows


def report(rows: list[dict], threshold: float) -> str:
    n = len(rows)
    found = [r for r in rows if r["found"]]
    miss = [r for r in rows if not r["found"]]
    no_blob = [r for r in miss if not r["loose_found"] and r["reason"].startswith("no hand-sized")]
    unconfident = [r for r in miss if r["reason"] == "no confident hand" and r["loose_found"]]
    localiser = [r for r in unconfident if r["crop_mm"] > ON_HAND_MM]
    confidence = [r for r in unconfident if r["crop_mm"] <= ON_HAND_MM]
    other = [r for r in miss if r not in no_blob and r not in unconfident]
    lines = [
        f"{n} frames: found {len(found)}; missed {len(miss)} = no blob {len(no_blob)} + localiser (crop > {ON_HAND_MM:g} mm "
        f"off the palm) {len(localiser)} + confidence (crop on the hand, below {threshold:.3f}) {len(confidence)} "
        f"+ plausibility / other {len(other)}",
    ]

    def stats(rs, key):
        v = np.array([r[key] for r in rs if key in r])
        return f"mean {v.mean():.1f}, median {np.median(v):.1f}" if len(v) else "-"

    if found:
        lines.append(f"found: MPJPE {stats(found, 'mpjpe')} mm; E3D {stats(found, 'e3d')} mm; E2D {stats(found, 'e2d')} px")
    for name, rs in (("localiser misses", localiser), ("confidence misses", confidence)):
        if rs:
            oracle = np.array([r.get("oracle_conf", 0.0) for r in rs])
            lines.append(
                f"{name}: accepted as they are MPJPE {stats(rs, 'mpjpe')} mm; E3D {stats(rs, 'e3d')} mm; "
                f"cropped at the true palm {int((oracle >= threshold).sum())} of {len(rs)} confident "
                f"(MPJPE {stats(rs, 'oracle_mpjpe')} mm)"
            )
    for e3d, e2d in ((5.0, 0.5), (7.0, 1.0)):
        fits = [r for r in unconfident if r.get("e3d", np.inf) < e3d and r.get("e2d", np.inf) < e2d]
        lines.append(
            f"misses the fit explains (E3D < {e3d:g} mm, E2D < {e2d:g} px): {len(fits)}, MPJPE {stats(fits, 'mpjpe')} mm"
        )
    oracle = np.array([r.get("oracle_conf", 0.0) for r in rows])
    lines.append(f"all frames cropped at the true palm: {np.mean(oracle >= threshold):.0%} confident")
    fitted = [r for r in rows if "e3d" in r]
    if len(fitted) > 2:
        rho = np.corrcoef([r["e3d"] for r in fitted], [r["mpjpe"] for r in fitted])[0, 1]
        lines.append(f"correlation of the fit's E3D with MPJPE over every frame with a hand (threshold off): {rho:.2f}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cameras", choices=("sr305", "random"), default="random")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--weights", type=weights_file, help="weights file, or a shipped model's name (default, mixed-cameras)")
    args = ap.parse_args()
    est = DepthPoseEstimator.load(args.weights) if args.weights else DepthPoseEstimator.default()
    print(report(frame_rows(est, args.frames, args.cameras), est.found_threshold))


if __name__ == "__main__":
    main()
