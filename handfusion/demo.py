"""``handfusion demo``: what exists of the system, run end to end on the embedded default.

Part 1 reproduces the supplement's Table 1; part 2 simulates a session of the whole wearable; part 3
runs the shipped depth estimator on it and lets the glove calibrate itself from the camera.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from . import conventions as cv
from .eval.angle_table import off_plane_noise
from .hand.angles import angles_from_joints
from .hand.kinematics import forward_kinematics
from .io.recording import read_recording
from .sensors.depth.estimator import DepthPoseEstimator
from .sensors.glove.calibration import GloveCalibrator
from .sensors.glove.model import GloveModel
from .sim.scenarios import PERIOD_KINDS
from .sim.session import SessionConfig, simulate_session
from .sim.users import User


def run_demo(output, duration_s: float, seed: int, table1) -> int:
    """Print the three parts of ``handfusion demo``; ``table1`` prints part 1."""
    print("handfusion demo, part 1: the supplement's Table 1 reproduced on simulated hands")
    print("(fixed-plane vs dynamic-plane angle extraction from joints regressed off the finger planes)\n")
    table1()

    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "demo_session.mcap"
    print(f"\nhandfusion demo, part 2: a {duration_s:.0f} s simulated session of the wearable -> {path}")
    start = time.perf_counter()
    simulate_session(SessionConfig(duration_s=duration_s, seed=seed), path, progress=True)
    elapsed = time.perf_counter() - start
    rec = read_recording(path)
    truth, depth = rec["truth/depth"], rec["depth"]["depth"]
    period = truth["period"][:, 0]
    print(f"simulated and written in {elapsed:.1f} s ({duration_s / elapsed:.1f}x real time), {path.stat().st_size / 1e6:.1f} MB")
    for name, stream in rec.streams.items():
        print(f"  {name:<15}{len(stream):>6} samples at {stream.rate_hz:6.1f} Hz")
    print(f"\n  {'period':<17}{'frames':>7}{'joints visible':>16}{'depth pixels':>13}")
    for k, kind in enumerate(PERIOD_KINDS):
        sel = period == k
        if sel.any():
            pixels = (depth[sel] > 0).sum(axis=(1, 2)).mean()
            print(f"  {kind:<17}{sel.sum():>7}{truth['visibility'][sel].mean():>15.0%}{pixels:>13.0f}")
    glove = rec["glove"]["readings"]
    gyro = rec["imu/hand"]["gyro"]
    print(f"\n  glove: {glove.shape[1]} sensors, {glove.min():.1f}-{glove.max():.1f} pF; "
          f"hand IMU gyro RMS {np.degrees(np.sqrt((gyro ** 2).mean())):.1f} deg/s")
    print(f"  inspect it with: handfusion info {path}")
    estimators_on_session(rec)
    return 0


def estimators_on_session(rec) -> None:
    """Part 3: the camera and glove estimators on the demo session; the glove calibrates from the camera."""
    print("\nhandfusion demo, part 3: the depth estimator and the glove estimator on that session")
    start = time.perf_counter()
    depth = DepthPoseEstimator.default().estimate_recording(rec, progress=True)
    truth = rec["truth/depth"]
    period = truth["period"][:, 0]
    err = np.linalg.norm(depth.joints - truth["joints"], axis=-1)  # NaN where no hand was found
    print(f"  depth estimator: {len(depth.hand_found)} frames in {time.perf_counter() - start:.1f} s")
    print(f"  {'period':<17}{'hand found':>11}{'MPJPE mm':>10}{'confidence':>12}")
    for k, kind in enumerate(PERIOD_KINDS):
        sel = period == k
        if sel.any():
            found = sel & depth.hand_found
            mpjpe = f"{np.nanmean(err[found]):10.1f}" if found.any() else f"{'-':>10}"
            print(f"  {kind:<17}{depth.hand_found[sel].mean():>10.0%}{mpjpe}{depth.confidence[sel].mean():>12.2f}")

    # Glove: calibrate on confident depth frames of the first visible period (labels by the fixed-plane
    # method), then compare glove-only angle errors in every period against the simulator's truth.
    model = User.from_dict(rec.metadata["user"]).hand_model()
    glove = rec["glove"]
    readings, t_glove = glove["readings"], glove.timestamps
    true_angles = rec["truth/glove"]["dofs"][:, cv.ARTICULATION]
    first_visible = next(p for p in rec.metadata["scenario"]["periods"] if p["kind"] == "visible")
    labelled = (truth.timestamps < first_visible["end_s"]) & depth.hand_found
    labels = angles_from_joints(depth.joints[labelled], "fixed", model)[:, cv.ARTICULATION]
    # A DOF's label is as confident as the less confident joint of its phalange.
    chain_conf = depth.confidence[labelled][:, cv.FINGER_CHAINS]
    phalange_conf = np.minimum(chain_conf[:, :, :-1], chain_conf[:, :, 1:])  # (n, 5, 3)
    dof_conf = np.zeros((len(labels), cv.N_DOF))
    dof_conf[:, cv.FLEXION] = phalange_conf
    dof_conf[:, cv.ABDUCTION] = phalange_conf[:, :, 0]
    nearest = np.clip(np.searchsorted(t_glove, truth.timestamps), 0, len(t_glove) - 1)
    base = GloveModel.default()
    from_estimator = GloveCalibrator(base)
    from_estimator.update(readings[nearest[labelled]], labels, dof_conf[:, cv.ARTICULATION], refit=True)
    # The same frames labelled as a depth network at its 10 mm target would: truth moved off the
    # finger planes (4-8 mm) plus 2 mm noise, then the fixed-plane method.
    visible = (truth.timestamps < first_visible["end_s"]) & truth["visibility"].all(axis=1)
    kin_normals = forward_kinematics(truth["dofs"], model).rotations[:, cv.FINGER_PHALANGES[:, 0]][..., 0]
    target_joints = off_plane_noise(truth["joints"], kin_normals, np.random.default_rng(0))
    target_labels = angles_from_joints(target_joints, "fixed", model)[:, cv.ARTICULATION]
    from_target = GloveCalibrator(base)
    from_target.update(readings[nearest[visible]], target_labels[visible], refit=True)
    estimates = {
        "uncalibrated": base.predict(readings).angles,
        "from this depth model": from_estimator.predict(readings).angles,
        "from 10 mm-class labels": from_target.predict(readings).angles,
    }
    glove_period = truth["period"][np.clip(np.searchsorted(truth.timestamps, t_glove), 0, len(period) - 1), 0]
    print(f"\n  glove-only angle error (deg) against the truth; calibrated on the first {first_visible['end_s']:.0f} s "
          f"({labelled.sum()} depth frames):")
    print(f"  {'period':<17}" + "".join(f"{name:>25}" for name in estimates))
    for k, kind in enumerate(PERIOD_KINDS):
        sel = glove_period == k
        if sel.any():
            print(f"  {kind:<17}" + "".join(f"{np.degrees(np.abs(a[sel] - true_angles[sel]).mean()):>25.2f}" for a in estimates.values()))
    print("  (labels from the shipped depth model, 12-17 mm MPJPE, are biased: calibrating on them does not help yet —"
          "\n   the depth model's accuracy target is what makes self-calibration pay off; see the issue notes)")
