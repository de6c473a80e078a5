"""Simulated glove data for training and evaluating glove models: readings with exact truth and
depth-like calibration labels.

A :class:`WearRecording` is one continuous wearing of the glove by one simulated user: the
readings of :class:`~handfusion.sim.glove.GloveSimulator` while the hand goes through gestures of
:class:`~handfusion.sim.session_motion.SessionMotion`.  :func:`depth_labels` turns its truth into
what a depth camera's joint estimator would teach the glove: angles measured by the fixed-plane
method on joints corrupted as a regression network corrupts them
(:func:`~handfusion.sim.regression_noise.off_plane_noise`).

Units: s, pF, rad.  Arrays are batch-first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ... import conventions as cv
from ...hand.angles import angles_from_joints
from ...hand.kinematics import forward_kinematics
from ...sim.glove.simulator import GloveSimulator
from ...sim.glove.wear import GloveWear
from ...sim.regression_noise import off_plane_noise
from ...sim.scenarios import Scenario
from ...sim.session_motion import SessionMotion
from ...sim.users import User

#: Users the shipped model is trained on; tests and benchmarks use users below 100.
TRAIN_USERS = range(100, 200)
#: Unseen users for evaluation.
EVAL_USERS = range(0, 20)
GLOVE_HZ = 60.0
DEPTH_HZ = 30.0


@dataclass(frozen=True, eq=False)
class WearRecording:
    """One wearing of the glove by one user.

    Attributes:
        user: the :class:`~handfusion.sim.users.User` index.
        t: ``(n,)`` s, glove timestamps (the glove was put on at 0).
        readings: ``(n, S)`` float32 pF.
        dofs: ``(n, N_DOF)`` the true hand DOFs (mm, rad).
        wear: the hidden per-wear glove parameters.
    """

    user: int
    t: np.ndarray
    readings: np.ndarray
    dofs: np.ndarray
    wear: GloveWear

    @property
    def angles(self) -> np.ndarray:
        """``(n, 20)`` rad, the true articulation DOFs."""
        return self.dofs[:, cv.ARTICULATION]

    def window(self, start_s: float, end_s: float) -> np.ndarray:
        """``(n,)`` bool: the frames with ``start_s <= t < end_s``."""
        return (self.t >= start_s) & (self.t < end_s)

    def select(self, frames) -> WearRecording:
        """The recording restricted to ``frames`` (a mask or indices)."""
        return WearRecording(self.user, self.t[frames], self.readings[frames], self.dofs[frames], self.wear)


def simulate_wear(
    user: int,
    duration_s: float,
    rng: np.random.Generator,
    glove: GloveSimulator | None = None,
    rate_hz: float = GLOVE_HZ,
    scenario: str = "visible",
    wear: GloveWear | None = None,
    motion_rng: np.random.Generator | None = None,
) -> WearRecording:
    """Simulate one fresh wearing of the glove by ``User.from_index(user)`` for ``duration_s`` s.

    The glove is put on at t = 0 (warm-up and drift start there); the hand moves through the
    gesture library (``scenario`` shapes the motion, e.g. ``"holding_object"``).  ``wear``: how the
    glove sits (default: drawn afresh).  ``motion_rng``: draws the motion (default ``rng``; the same
    seed gives every user the same gestures at the same times).
    """
    if not duration_s > 0 or not rate_hz > 0:
        raise ValueError(f"duration and rate must be positive, got {duration_s} s at {rate_hz} Hz")
    glove = GloveSimulator() if glove is None else glove
    person = User.from_index(int(user))
    model = person.hand_model()
    motion = SessionMotion.draw(
        person, Scenario.from_name(scenario, float(duration_s)), rng if motion_rng is None else motion_rng
    )
    t = np.arange(int(np.floor(duration_s * rate_hz + 1e-9))) / rate_hz
    dofs = motion.sample(t, model).dofs
    wear = GloveWear.sample(rng, n_sensors=glove.n_sensors) if wear is None else wear
    readings = glove.readings(dofs, model, wear, rng, t)
    return WearRecording(int(user), t, readings, dofs, wear)


@dataclass(frozen=True, eq=False)
class DepthLabels:
    """Depth-derived calibration labels on some glove frames.

    Attributes:
        frames: ``(m,)`` indices into the recording's glove frames.
        angles: ``(m, 20)`` rad, fixed-plane angles of the noisy joints.
        confidence: ``(m, 20)`` in [0, 1], per DOF.
    """

    frames: np.ndarray
    angles: np.ndarray
    confidence: np.ndarray


def depth_labels(
    recording: WearRecording,
    rng: np.random.Generator,
    start_s: float = 0.0,
    end_s: float = np.inf,
    rate_hz: float = DEPTH_HZ,
    confidence=(0.8, 1.0),
) -> DepthLabels:
    """Labels a depth camera at ``rate_hz`` would give while it sees the hand in ``[start_s, end_s)``.

    Each label is ``angles_from_joints(off_plane_noise(true_joints), "fixed", hand)``; its
    per-DOF confidence is uniform in ``confidence`` (the estimator is not built yet).
    """
    t = recording.t
    step = max(int(round((len(t) / max(t[-1] - t[0], 1e-9)) / rate_hz)), 1) if len(t) > 1 else 1
    frames = np.flatnonzero(recording.window(start_s, end_s))
    frames = frames[(frames % step) == 0]
    model = User.from_index(recording.user).hand_model()
    if len(frames) == 0:
        empty = np.zeros((0, len(cv.ARTICULATION)))
        return DepthLabels(frames, empty, empty.copy())
    kin = forward_kinematics(recording.dofs[frames], model)
    normals = kin.rotations[:, cv.FINGER_PHALANGES[:, 0]][..., 0]  # each digit's flexion axis
    joints = off_plane_noise(kin.joints, normals, rng)
    angles = angles_from_joints(joints, "fixed", model)[:, cv.ARTICULATION]
    conf = rng.uniform(*confidence, size=angles.shape)
    return DepthLabels(frames, angles, conf)


def simulate_dataset(
    users,
    wears_per_user: int,
    minutes_per_wear: float,
    rng: np.random.Generator,
    sample_hz: float = 10.0,
    glove: GloveSimulator | None = None,
    progress=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Many users, each with several fresh wearings: ``readings (N, S)`` pF, ``angles (N, 20)`` rad,
    ``group (N,)`` (one id per wearing).

    Each wearing is simulated at the glove's 60 Hz (creep, drift and noise as in use) and kept at
    ``sample_hz`` (neighbouring 60 Hz frames are nearly identical).  ``progress(k)`` is called
    after each wearing when given.
    """
    readings, angles, group = [], [], []
    keep = max(int(round(GLOVE_HZ / sample_hz)), 1)
    k = 0
    for user in users:  # one simulation per wearing, each vectorised over its frames
        for _ in range(wears_per_user):
            rec = simulate_wear(user, 60.0 * minutes_per_wear, rng, glove)
            offset = int(rng.integers(keep))
            readings.append(rec.readings[offset::keep])
            angles.append(rec.angles[offset::keep])
            group.append(np.full(len(readings[-1]), k))
            k += 1
            if progress is not None:
                progress(1)
    return np.concatenate(readings), np.concatenate(angles), np.concatenate(group)
