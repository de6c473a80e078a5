"""The supplement's Table 1: fixed-plane versus dynamic-plane angles on regressed-like joints.

Joints come from forward kinematics of seeded natural motion and are corrupted the way a
per-joint regression network corrupts them: each digit's joints leave the digit's plane
(σ drawn per digit in 4–8 mm), plus isotropic noise.  Errors are absolute angle differences
to the ground-truth DOFs, summarised per flexion joint as mean, median and variance.

Joint labels follow the supplement's sphere-mesh naming: a phalange is named after the centre it
ends at, so "Index Top" is the distal phalange's flexion (DIP), "Middle Bottom" the proximal
phalange's (MCP) and "Thumb Bottom" the thumb metacarpal's (CMC).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import conventions as cv
from ..hand.angles import METHODS, angles_from_joints
from ..hand.kinematics import forward_kinematics
from ..hand.model import default_hand
from ..sim.motion import random_motion
from ..sim.regression_noise import off_plane_noise

#: ``(15,)`` the flexion DOFs, digit by digit, proximal to distal.
FLEXION_DOFS = cv.FLEXION.reshape(-1)
_PHALANGE_END = ("Bottom", "Middle", "Top")
#: Supplement-style label of each flexion DOF.
FLEXION_LABELS: tuple[str, ...] = tuple(f"{f.capitalize()} {_PHALANGE_END[k]}" for f in cv.FINGERS for k in range(3))
#: The joints the supplement's Table 1 reports.
SUPPLEMENT_JOINTS = ("Index Top", "Middle Bottom", "Ring Top", "Pinky Bottom", "Thumb Bottom")


@dataclass(frozen=True)
class AngleErrorTable:
    """Absolute flexion errors per method: ``stats[method]`` is ``(15, 3)`` mean, median (rad), variance (rad²)."""

    title: str
    n_frames: int
    stats: dict

    def wins(self, statistic: int, joints=range(3, 15)) -> bool:
        """Whether the fixed-plane method is below the dynamic one on ``statistic`` for ``joints``."""
        return bool(np.all(self.stats["fixed"][list(joints), statistic] < self.stats["dynamic"][list(joints), statistic]))

    def format(self, joints: tuple[str, ...] | None = None) -> str:
        """The table in the supplement's layout: per joint, mean, median, variance for both methods."""
        head = f"{'Joint':<15}{'DOF':<20}{'Fixed plane':^27}{'Dynamic plane':^27}"
        sub = f"{'':<35}" + f"{'mu rad':>9}{'med rad':>9}{'var rad2':>9}" * 2
        rows = [self.title, head, sub]
        for label in FLEXION_LABELS if joints is None else joints:
            j = FLEXION_LABELS.index(label)
            values = "".join(f"{v:>9.3f}" for m in ("fixed", "dynamic") for v in self.stats[m][j])
            rows.append(f"{label:<15}{cv.DOF_NAMES[FLEXION_DOFS[j]]:<20}{values}")
        return "\n".join(rows)


def _summary(errors: np.ndarray) -> np.ndarray:
    return np.stack([errors.mean(axis=0), np.median(errors, axis=0), errors.var(axis=0)], axis=-1)


def angle_error_table(true_dofs, joints, title: str, model=None) -> AngleErrorTable:
    """Compare both angle methods on ``joints (n, 21, 3)`` against ``true_dofs (n, N_DOF)``."""
    stats = {}
    for method in METHODS:
        estimate = angles_from_joints(joints, method, model)
        stats[method] = _summary(np.abs(estimate[:, FLEXION_DOFS] - np.asarray(true_dofs)[:, FLEXION_DOFS]))
    return AngleErrorTable(title=title, n_frames=len(joints), stats=stats)


@dataclass(frozen=True)
class Table1Run:
    """The frames Table 1 is computed on: true ``dofs (N, N_DOF)`` (mm, rad) and the regressed-like
    joints made from them, ``off_plane`` and ``isotropic`` ``(N, 21, 3)`` mm."""

    dofs: np.ndarray
    off_plane: np.ndarray
    isotropic: np.ndarray

    @classmethod
    def simulate(cls, n_sequences: int = 8, n_frames: int = 900, seed: int = 0) -> Table1Run:
        """Seeded sequences of unseen hand sizes: each a hand of random adult size (length
        170–205 mm, breadth 75–95 mm) moving naturally for ``n_frames`` frames at 30 Hz."""
        rng = np.random.default_rng(seed)
        dofs, off_plane, isotropic = [], [], []
        for _ in range(n_sequences):  # a handful of sequences, each vectorised over its frames
            hand = default_hand("right", rng.uniform(170.0, 205.0), rng.uniform(75.0, 95.0))
            seq = random_motion(n_frames, rng)
            kin = forward_kinematics(seq, hand)
            normals = kin.rotations[:, cv.FINGER_PHALANGES[:, 0]][..., 0]  # flexion axes
            dofs.append(seq)
            off_plane.append(off_plane_noise(kin.joints, normals, rng))
            isotropic.append(off_plane_noise(kin.joints, normals, rng, sigma_mm=None, isotropic_mm=4.0))
        return cls(np.concatenate(dofs), np.concatenate(off_plane), np.concatenate(isotropic))


def reproduce_table1(
    n_sequences: int = 8,
    n_frames: int = 900,
    seed: int = 0,
    run: Table1Run | None = None,
) -> tuple[AngleErrorTable, AngleErrorTable]:
    """Table 1 on seeded sequences of unseen hand sizes (:meth:`Table1Run.simulate`, or ``run``):
    off-plane noise, and isotropic noise only.  Angles are measured with the default hand (the
    project's hands share their rest frames across sizes)."""
    run = Table1Run.simulate(n_sequences, n_frames, seed) if run is None else run
    total = len(run.dofs)
    return (
        angle_error_table(run.dofs, run.off_plane, f"Off-plane noise (per-digit sigma 4-8 mm) + 2 mm isotropic, {total} frames"),
        angle_error_table(run.dofs, run.isotropic, f"Isotropic noise only (4 mm per axis), {total} frames"),
    )
