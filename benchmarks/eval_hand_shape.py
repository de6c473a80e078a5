"""Hand-shape adaptation accuracy: bone lengths from 30 s of regressed-like depth joints.

For unseen simulated users, 30 s of natural motion at 30 Hz is corrupted the way a depth
network corrupts joints (off the finger planes by 4-8 mm per digit, plus 2 mm isotropic) and fed
to :class:`~handfusion.calibration.hand_shape.HandShapeEstimator`.  Prints the bone-length error
against the user's true model, and the error of the median-hand template for comparison.

    python benchmarks/eval_hand_shape.py [--users 20] [--seconds 30]
"""

from __future__ import annotations

import argparse

import numpy as np

from handfusion import conventions as cv
from handfusion.calibration.hand_shape import HandShapeEstimator
from handfusion.hand.kinematics import forward_kinematics
from handfusion.hand.model import default_hand
from handfusion.sim.motion import random_motion
from handfusion.sim.regression_noise import off_plane_noise
from handfusion.sim.users import User


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--users", type=int, default=20)
    parser.add_argument("--seconds", type=float, default=30.0)
    args = parser.parse_args(argv)
    template = default_hand()
    errors, template_errors = [], []
    for index in range(args.users):  # one user at a time, each vectorised over its frames
        user = User.from_index(index)
        truth = user.hand_model()
        rng = np.random.default_rng(1000 + index)
        kin = forward_kinematics(random_motion(int(30 * args.seconds), rng), truth)
        normals = kin.rotations[:, cv.FINGER_PHALANGES[:, 0]][..., 0]
        joints = off_plane_noise(kin.joints, normals, rng)
        estimate = HandShapeEstimator(template).update(joints, np.ones(joints.shape[:2]))
        errors.append(np.abs(estimate.phalange_lengths - truth.phalange_lengths))
        template_errors.append(np.abs(template.phalange_lengths - truth.phalange_lengths))
    errors, template_errors = np.array(errors), np.array(template_errors)
    print(f"bone lengths after {args.seconds:.0f} s of depth frames, {args.users} unseen users (15 phalanges each)")
    print(
        f"  estimated       mean {errors.mean():5.2f} mm   p95 {np.percentile(errors, 95):5.2f} mm   max {errors.max():5.2f} mm   (target <= 2 mm)"
    )
    print(
        f"  template hand   mean {template_errors.mean():5.2f} mm   p95 {np.percentile(template_errors, 95):5.2f} mm   max {template_errors.max():5.2f} mm"
    )
    print("  per digit (max mm): " + ", ".join(f"{f} {errors[:, i].max():.2f}" for i, f in enumerate(cv.FINGERS)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
