"""Natural hand motion: random key poses inside the joint limits joined by minimum-jerk moves.

Vectorised over frames: key poses are drawn first, then every frame is interpolated at once.
"""

from __future__ import annotations

import numpy as np

from .. import conventions as cv
from ..hand.rotations import matrix_from_rotvec, rotvec_from_matrix

#: Camera frame (z forward, y down): a hand with its palm towards the camera, fingers up.
PALM_TO_CAMERA = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])

# Share of each articulation DOF's range that relaxed everyday poses use (hyperextension rare).
_FLEXION_SPAN = (0.0, 0.85)
_ABDUCTION_SPAN = 0.7
_DIP_PER_PIP = 2.0 / 3.0  # DIP flexion couples to PIP flexion (tendon coupling)


def minimum_jerk(s):
    """Minimum-jerk profile ``10 s^3 - 15 s^4 + 6 s^5`` on ``s`` in [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def random_key_poses(n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, 20)`` articulation key poses (rad, :data:`~handfusion.conventions.ARTICULATION` order)."""
    lo, hi = cv.DOF_LOWER[cv.ARTICULATION], cv.DOF_UPPER[cv.ARTICULATION]
    kinds = [cv.DOFS[i].kind for i in cv.ARTICULATION]
    names = cv.ARTICULATION_NAMES
    u = rng.uniform(size=(n, len(names)))
    poses = np.empty((n, len(names)))
    for j, (kind, name) in enumerate(zip(kinds, names)):  # over 20 DOF columns, not frames
        if kind == "abduction" or name.startswith("thumb"):
            mid, half = 0.5 * (lo[j] + hi[j]), 0.5 * (hi[j] - lo[j]) * _ABDUCTION_SPAN
            poses[:, j] = mid + (2.0 * u[:, j] - 1.0) * half
        else:
            a, b = _FLEXION_SPAN
            poses[:, j] = max(lo[j], 0.0) + (a + (b - a) * u[:, j]) * hi[j]
    # DIP follows PIP, with a little individual freedom.
    pip = [names.index(f"{f}_pip_flexion") for f in cv.FINGERS[1:]]
    dip = [names.index(f"{f}_dip_flexion") for f in cv.FINGERS[1:]]
    poses[:, dip] = _DIP_PER_PIP * poses[:, pip] + rng.normal(0.0, 0.05, (n, len(dip)))
    return np.clip(poses, lo, hi)


def random_motion(
    n_frames: int,
    rng: np.random.Generator,
    fps: float = 30.0,
    distance_mm: float = 450.0,
    hold_s: tuple[float, float] = (0.2, 0.8),
    move_s: tuple[float, float] = (0.4, 1.2),
    tremor_rad: float = 0.004,
) -> np.ndarray:
    """``(n_frames, N_DOF)`` DOFs of a hand moving naturally in front of a camera (mm, rad).

    The hand holds random key poses and moves between them along minimum-jerk profiles, with a
    small physiological tremor; the wrist wanders slowly around ``distance_mm`` in front of the
    camera with the palm roughly towards it.  Camera frame: x right, y down, z forward.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be positive, got {n_frames}")
    t = np.arange(n_frames) / fps
    duration = t[-1] + 1.0 / fps
    # Key times: alternate holds and moves until the sequence is covered.
    mean_step = np.mean(hold_s) + np.mean(move_s)
    n_keys = int(np.ceil(duration / mean_step)) + 2
    holds = rng.uniform(*hold_s, n_keys)
    moves = rng.uniform(*move_s, n_keys)
    starts = np.concatenate([[0.0], np.cumsum(holds + moves)[:-1]]) - rng.uniform(0, mean_step)
    keys = random_key_poses(n_keys + 1, rng)
    k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, n_keys - 1)
    s = minimum_jerk((t - starts[k] - holds[k]) / moves[k])[:, None]
    articulation = keys[k] + (keys[k + 1] - keys[k]) * s
    # Tremor: a few percent of a degree at 8–12 Hz, independent per DOF.
    freq = rng.uniform(8.0, 12.0, articulation.shape[1])
    phase = rng.uniform(0.0, 2 * np.pi, articulation.shape[1])
    articulation += tremor_rad * np.sin(2 * np.pi * freq * t[:, None] + phase)
    articulation = np.clip(articulation, cv.DOF_LOWER[cv.ARTICULATION], cv.DOF_UPPER[cv.ARTICULATION])

    dofs = np.zeros((n_frames, cv.N_DOF))
    dofs[:, cv.ARTICULATION] = articulation
    # Slow wrist wander (a sum of low-frequency sinusoids) and orientation sway.
    def wander(amplitude, size):
        f = rng.uniform(0.05, 0.3, (3, size))
        p = rng.uniform(0.0, 2 * np.pi, (3, size))
        return amplitude * np.sin(2 * np.pi * f[None] * t[:, None, None] + p[None]).sum(axis=1) / 3.0

    position = np.array([0.0, 40.0, distance_mm]) + wander(np.array([60.0, 40.0, 60.0]), 3)
    sway = wander(np.radians([25.0, 25.0, 20.0]), 3)
    dofs[:, cv.GLOBAL_TRANSLATION] = position
    dofs[:, cv.GLOBAL_ROTATION] = rotvec_from_matrix(matrix_from_rotvec(sway) @ PALM_TO_CAMERA)
    return dofs
