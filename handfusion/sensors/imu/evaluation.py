"""Evaluation on simulated sessions: calibrate on the visible part, dead-reckon a full occlusion.

The real depth estimator does not exist yet, so its labels are the simulator's truth plus noise
(:func:`depth_labels_from_truth`): the wrist with ``wrist_sd_mm`` per axis (5 mm: 8.7 mm RMS in 3D)
and the hand frame turned by a random rotation vector with ``rotation_sd_deg`` per axis (1.75 deg:
3.0 deg RMS), white, on frames where at least ``min_visible_fraction`` of the joints are visible.

Truth during the occlusion: the hand frame from ``forward_kinematics(truth dofs)`` and the wrist
``truth joints[:, 0]``, at the depth camera's 30 Hz.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ... import conventions as cv
from ...hand.kinematics import forward_kinematics
from ...hand.rotations import matrix_from_rotvec
from ...io.recording.reader import read_recording
from ...sim.scenarios import PERIOD_KINDS, Period, Scenario
from ...sim.session import SessionConfig, simulate_session
from ...sim.users import User
from ._geometry import rotation_angle
from .ahrs import AhrsConfig, track_recording
from .arm import estimate_arm
from .calibration import ArmCalibration, ArmPrior, DepthLabels, calibrate_arm, mounting_errors_deg, nominal_mountings

#: The targets of issue 5 during a 10 s full occlusion after calibration.
TARGET_ORIENTATION_DEG = 3.0
TARGET_WRIST_MM = 20.0


def occlusion_scenario(visible_s: float = 30.0, occluded_s: float = 10.0) -> Scenario:
    """``visible`` for ``visible_s`` then ``fully_occluded`` for ``occluded_s``."""
    if not (visible_s > 0 and occluded_s > 0):
        raise ValueError(f"period durations must be positive, got {visible_s}, {occluded_s}")
    end = visible_s + occluded_s
    return Scenario("visible_then_occluded", (Period("visible", 0.0, visible_s), Period("fully_occluded", visible_s, end)))


def simulate_occlusion_session(path, seed: int, user: int, visible_s: float = 30.0, occluded_s: float = 10.0, **kwargs) -> Path:
    """Simulate a :func:`occlusion_scenario` session into ``path`` (extra ``SessionConfig`` fields via kwargs)."""
    scenario = occlusion_scenario(visible_s, occluded_s)
    return simulate_session(SessionConfig(scenario=scenario, seed=seed, user=user, **kwargs), path)


def recording_user(recording) -> User:
    """The simulated user of a recording (from its metadata)."""
    return User.from_dict(recording.metadata["user"])


@dataclass(frozen=True, eq=False)
class Truth:
    """Simulator truth at the depth frames: ``timestamps (n,)``, ``hand_rotation (n, 3, 3)``,
    ``wrist_mm (n, 3)``, ``visible_fraction (n,)`` and ``period`` kind names ``(n,)``."""

    timestamps: np.ndarray
    hand_rotation: np.ndarray
    wrist_mm: np.ndarray
    visible_fraction: np.ndarray
    period: np.ndarray


def truth_at_depth(recording) -> Truth:
    """:class:`Truth` from a simulated recording's ``truth/depth`` stream."""
    stream = recording["truth/depth"]
    kin = forward_kinematics(np.asarray(stream["dofs"], float), recording_user(recording).hand_model())
    return Truth(
        np.asarray(stream.timestamps, float),
        kin.rotations[:, cv.HAND],
        np.asarray(stream["joints"], float)[:, cv.WRIST],
        np.asarray(stream["visibility"], float).mean(axis=1),
        np.array(PERIOD_KINDS)[np.asarray(stream["period"])[:, 0]],
    )


def depth_labels_from_truth(
    truth: Truth,
    rng: np.random.Generator,
    wrist_sd_mm: float = 5.0,
    rotation_sd_deg: float = 1.75,
    min_visible_fraction: float = 0.5,
) -> DepthLabels:
    """Stand-in depth-tracker labels: truth plus white noise, confident where enough joints are visible."""
    n = len(truth.timestamps)
    noise_rot = matrix_from_rotvec(rng.normal(0.0, math.radians(rotation_sd_deg), (n, 3)))
    wrist = truth.wrist_mm + rng.normal(0.0, wrist_sd_mm, (n, 3))
    confidence = (truth.visible_fraction >= min_visible_fraction).astype(float)
    return DepthLabels(truth.timestamps, truth.hand_rotation @ noise_rot, wrist, confidence)


def true_mountings(recording) -> dict:
    """``{segment: (3, 3)}`` the simulator's worn mountings (metadata ``truth``)."""
    names = {p["name"]: p["segment"] for p in recording.metadata["imus"]["placements"]}
    truth = recording.metadata["truth"]["imu_mounting_rotation"]
    return {names[name]: np.array(m, float) for name, m in truth.items()}


@dataclass(frozen=True, eq=False)
class Errors:
    """Per-frame errors during the occlusion: ``orientation_deg (n,)`` and ``wrist_mm (n,)``."""

    orientation_deg: np.ndarray
    wrist_mm: np.ndarray

    @property
    def summary(self) -> dict:
        o, w = self.orientation_deg, self.wrist_mm
        return {
            "orientation_mean_deg": float(o.mean()),
            "orientation_p95_deg": float(np.percentile(o, 95)),
            "wrist_mean_mm": float(w.mean()),
            "wrist_p95_mm": float(np.percentile(w, 95)),
        }

    def meets_targets(self) -> bool:
        """Mean hand-orientation and wrist errors within the targets."""
        return bool(self.orientation_deg.mean() <= TARGET_ORIENTATION_DEG and self.wrist_mm.mean() <= TARGET_WRIST_MM)


@dataclass(frozen=True, eq=False)
class SessionEvaluation:
    """One session: errors per method (``nominal``, ``nominal+anchor``, ``calibrated``,
    ``calibrated+anchor``), the calibration, and its errors against the simulator's truth."""

    name: str
    errors: Mapping[str, Errors]
    calibration: ArmCalibration
    mounting_error_deg: Mapping[str, float]
    upper_arm_error_mm: float
    forearm_error_mm: float
    shoulder_error_mm: float
    occluded_s: float
    issues: tuple[str, ...] = field(default=())


def evaluate_recording(
    path, seed: int = 0, config: AhrsConfig = AhrsConfig(), anchor_s: float = 1.0, label_kwargs: Mapping | None = None
) -> SessionEvaluation:
    """Calibrate on the visible part of a simulated recording and score the fully occluded part.

    The labels (seeded by ``seed``) are restricted to the ``visible`` periods before the first
    ``fully_occluded`` one; errors are over the depth frames of that occlusion.
    """
    recording = read_recording(path)
    truth = truth_at_depth(recording)
    occluded = truth.period == "fully_occluded"
    if not occluded.any():
        raise ValueError(f"{path}: no fully_occluded period to evaluate")
    start = truth.timestamps[occluded][0]
    occ = occluded & (np.cumsum(~occluded & (truth.timestamps > start)) == 0)  # the first occluded period
    labels = depth_labels_from_truth(truth, np.random.default_rng(seed), **dict(label_kwargs or {}))
    labels = labels.select((truth.period == "visible") & (truth.timestamps < start))

    tracks = track_recording(recording, config)
    user = recording_user(recording)
    nominal = nominal_mountings(recording.metadata)
    prior = ArmPrior.for_side(user.side)
    calibrations = {
        "nominal": ArmCalibration.nominal(nominal, prior),
        "calibrated": calibrate_arm(tracks, labels, nominal, prior, user.hand_model()),
    }
    t = truth.timestamps[occ]
    errors = {}
    for name, calibration in calibrations.items():
        for anchored in (False, True):
            est = estimate_arm(tracks, calibration, t, anchor=labels if anchored else None, anchor_s=anchor_s)
            key = name + ("+anchor" if anchored else "")
            errors[key] = Errors(
                np.degrees(rotation_angle(truth.hand_rotation[occ], est.hand_rotation)),
                np.linalg.norm(est.wrist_mm - truth.wrist_mm[occ], axis=1),
            )
    calibrated = calibrations["calibrated"]
    return SessionEvaluation(
        name=Path(path).stem,
        errors=errors,
        calibration=calibrated,
        mounting_error_deg=mounting_errors_deg(calibrated, true_mountings(recording)),
        upper_arm_error_mm=calibrated.upper_arm_mm - user.upper_arm_mm,
        forearm_error_mm=calibrated.forearm_mm - user.forearm_mm,
        shoulder_error_mm=float(np.linalg.norm(calibrated.shoulder_mm - np.asarray(user.shoulder_mm))),
        occluded_s=float(t[-1] - t[0]) if len(t) > 1 else 0.0,
        issues=est.issues,
    )
