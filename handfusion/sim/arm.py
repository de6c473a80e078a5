"""The arm chain: shoulder → upper arm → forearm → hand, placing the hand in front of the camera.

A wrist target is reached by two-link inverse kinematics with a swivel angle for the elbow;
the forearm's roll sets where the palm faces; the hand hangs off the forearm by the wrist angles.
Segment frames follow the hand's convention: +Y distal along the segment, +Z volar.
Camera frame: x right, y down, z forward; millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import conventions as cv
from ..hand.model import HandModel
from ..hand.rotations import joint_rotation, rotvec_from_matrix

_DOWN = np.array([0.0, 1.0, 0.0])
_TOWARDS_CAMERA = np.array([0.0, 0.0, -1.0])


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _orthogonal_unit(reference, axis):
    """``reference`` made orthogonal to unit ``axis`` and normalised (broadcast over frames)."""
    return _unit(reference - np.sum(reference * axis, axis=-1, keepdims=True) * axis)


@dataclass(frozen=True)
class ArmPose:
    """Arm segments over time: ``(n, 3)`` joint positions (mm) and ``(n, 3, 3)`` segment frames."""

    shoulder: np.ndarray
    elbow: np.ndarray
    wrist: np.ndarray
    upper_arm_rotation: np.ndarray
    forearm_rotation: np.ndarray


@dataclass(frozen=True)
class ArmChain:
    """A shoulder fixed in the camera frame and the two arm segments' lengths (mm)."""

    shoulder_mm: tuple[float, float, float]
    upper_arm_mm: float
    forearm_mm: float

    def __post_init__(self):
        if not (self.upper_arm_mm > 0 and self.forearm_mm > 0):
            raise ValueError(f"arm segment lengths must be positive, got {self.upper_arm_mm}, {self.forearm_mm}")

    @property
    def reach_mm(self) -> float:
        return self.upper_arm_mm + self.forearm_mm

    def solve(self, wrist, swivel=0.0, roll=0.0) -> ArmPose:
        """Reach ``wrist (n, 3)`` mm; ``swivel (n,)`` rad turns the elbow about the shoulder–wrist
        line (0: elbow hanging down), ``roll (n,)`` rad pronates the forearm (0: palm to the camera).

        Targets beyond 97 % of the reach are pulled in along the shoulder–wrist line.
        """
        wrist = np.atleast_2d(np.asarray(wrist, float))
        n = len(wrist)
        shoulder = np.broadcast_to(np.asarray(self.shoulder_mm, float), (n, 3))
        l1, l2 = self.upper_arm_mm, self.forearm_mm
        d = wrist - shoulder
        dist = np.linalg.norm(d, axis=-1)
        along = d / dist[:, None]
        dist = np.clip(dist, abs(l1 - l2) + 1.0, 0.97 * (l1 + l2))
        wrist = shoulder + along * dist[:, None]
        a = (l1 * l1 - l2 * l2 + dist * dist) / (2.0 * dist)
        h = np.sqrt(np.maximum(l1 * l1 - a * a, 0.0))
        u = _orthogonal_unit(_DOWN, along)
        v = np.cross(along, u)
        swivel = np.broadcast_to(np.asarray(swivel, float), (n,))
        elbow = shoulder + a[:, None] * along + h[:, None] * (np.cos(swivel)[:, None] * u + np.sin(swivel)[:, None] * v)

        y_fore = _unit(wrist - elbow)
        roll = np.broadcast_to(np.asarray(roll, float), (n,))
        z0 = _orthogonal_unit(_TOWARDS_CAMERA, y_fore)
        x0 = np.cross(y_fore, z0)
        z_fore = np.cos(roll)[:, None] * z0 + np.sin(roll)[:, None] * x0
        forearm = np.stack([np.cross(y_fore, z_fore), y_fore, z_fore], axis=-1)

        y_up = _unit(elbow - shoulder)
        z_up = _orthogonal_unit(y_fore, y_up)  # the elbow bends towards the upper arm's +Z
        upper = np.stack([np.cross(y_up, z_up), y_up, z_up], axis=-1)
        return ArmPose(shoulder=shoulder, elbow=elbow, wrist=wrist, upper_arm_rotation=upper, forearm_rotation=forearm)


def hand_dofs(arm: ArmPose, articulation, wrist_angles, model: HandModel) -> np.ndarray:
    """``(n, N_DOF)`` hand DOFs whose forearm frame is ``arm``'s (mm, rad).

    ``articulation (n, 20)`` digit angles; ``wrist_angles (n, 2)`` wrist flexion and abduction (rad).
    The hand frame is the forearm frame turned back through the wrist joint as the model defines it.
    """
    n = len(arm.wrist)
    wrist_angles = np.asarray(wrist_angles, float)
    signs = model.dof_signs[cv.WRIST_DOFS]
    # Forward kinematics has forearm = hand @ rest @ J(wrist); invert for the hand.
    local = model.rest_rotations[cv.FOREARM] @ joint_rotation(signs[0] * wrist_angles[:, 0], signs[1] * wrist_angles[:, 1])
    hand = arm.forearm_rotation @ np.swapaxes(local, -1, -2)
    dofs = np.zeros((n, cv.N_DOF))
    dofs[:, cv.GLOBAL_TRANSLATION] = arm.wrist
    dofs[:, cv.GLOBAL_ROTATION] = rotvec_from_matrix(hand @ model.rest_rotations[cv.HAND].T)
    dofs[:, cv.WRIST_DOFS] = wrist_angles
    dofs[:, cv.ARTICULATION] = articulation
    return dofs
