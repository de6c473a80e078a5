"""How many of the true joints ``evaluate-real``'s "joints on the observed surface" passes, by camera.

A label-free check is only as strict as it is fair: on the held-out randomised-camera frames
(``evaluate-depth --cameras random``'s set), the true joints of the frames with the hand visible
are tested as ``evaluate-real`` tests an estimate (``joints_on_surface``, the template hand's
radii), beside the rule it replaced in the same run (the disc's median within 30 mm of the
sphere's front).  Visible joints (in view, unoccluded) should pass; hidden ones (behind a finger
or a held object) fail where whatever hides them is more than 30 mm in front.  The estimator's
joints are tested too when ``--estimate`` is given, split by their true error.  Never asserts.

    python benchmarks/surface_check_ceiling.py [--frames 300] [--seed 12345] [--estimate]
"""

from __future__ import annotations

import argparse
import warnings
from collections import defaultdict

import numpy as np

from handfusion.camera import CAMERA_MODELS
from handfusion.hand.model import default_hand
from handfusion.sensors.depth.eval_real import SURFACE_TOLERANCE_MM, disc_depths, joints_on_surface
from handfusion.sensors.depth.synth.config import SceneConfig
from handfusion.sensors.depth.synth.frames import frame_rng, synth_frame


def median_rule(depth_mm, intrinsics, joints, radii) -> np.ndarray:
    """The replaced rule: the median of the valid depth in the disc (radius at least 2.5 px, and
    at least the 5x5 window) within 30 mm of the sphere's front."""
    in_view, depth = disc_depths(depth_mm, intrinsics, joints, radii, box_px=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an empty disc
        obs = np.nanmedian(depth, axis=1)
    with np.errstate(invalid="ignore"):
        return in_view & (np.abs(joints[:, 2] - radii - obs) <= SURFACE_TOLERANCE_MM)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--estimate", action="store_true", help="also test the shipped estimator's joints")
    args = ap.parse_args()
    template = default_hand("right")
    radii = template.radii[template.hd_centre_index]
    estimator = None
    if args.estimate:
        from handfusion.sensors.depth.cascade import load_estimator

        estimator = load_estimator(None)
    rules = {"share (evaluate-real)": joints_on_surface, "median (replaced)": median_rule}
    passed = {name: defaultdict(list) for name in rules}
    for i in range(args.frames):
        fr = synth_frame(frame_rng(args.seed, i), SceneConfig.test_random())
        if fr.visibility.mean() < 0.5:
            continue
        depth_mm = fr.depth.astype(np.float32) * np.float32(fr.intrinsics.depth_unit_mm)
        r_px = fr.intrinsics.fx * radii / fr.joints[:, 2]
        family = CAMERA_MODELS[fr.camera].family
        pose = estimator.estimate(fr.depth, fr.intrinsics) if estimator is not None else None
        for name, rule in rules.items():
            on = rule(depth_mm, fr.intrinsics, fr.joints, radii)
            acc = passed[name]
            acc["visible"] += on[fr.visibility].tolist()
            acc["hidden"] += on[~fr.visibility].tolist()
            acc[f"visible, {family}"] += on[fr.visibility].tolist()
            acc["visible, disc under 2 px"] += on[fr.visibility & (r_px < 2)].tolist()
            acc["visible, disc 2-4 px"] += on[fr.visibility & (r_px >= 2) & (r_px < 4)].tolist()
            acc["visible, disc 4 px or more"] += on[fr.visibility & (r_px >= 4)].tolist()
            if pose is not None and pose.hand_found:
                est = rule(depth_mm, fr.intrinsics, pose.joints, radii)
                error = np.linalg.norm(pose.joints - fr.joints, axis=1)
                acc["estimate, error under 15 mm"] += est[error < 15].tolist()
                acc["estimate, error over 40 mm"] += est[error > 40].tolist()
                acc["estimate, every joint of a found hand"] += est.tolist()
    print(
        f"randomised-camera test frames, seed {args.seed}, {args.frames} frames (those with the hand visible); share of joints passing"
    )
    keys = list(passed["share (evaluate-real)"])
    print(f"{'joints':<40} " + " ".join(f"{name:>22}" for name in rules) + "   n")
    for key in keys:
        cells = [passed[name][key] for name in rules]
        print(f"{key:<40} " + " ".join(f"{np.mean(c) if c else float('nan'):22.3f}" for c in cells) + f"   {len(cells[0])}")


if __name__ == "__main__":
    main()
