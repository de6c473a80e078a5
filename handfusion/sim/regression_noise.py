"""Joints as a per-joint regression network gets them wrong: each digit off its plane, plus noise.

A depth network regressing 21 joints independently keeps them near the hand's surface but lets
each digit's joints leave the plane the digit flexes in (the supplement's Table 1 measures how the
fixed- and dynamic-plane angles cope with that).  Units: mm.
"""

from __future__ import annotations

import numpy as np

from .. import conventions as cv


def off_plane_noise(
    joints, plane_normals, rng: np.random.Generator, sigma_mm=(4.0, 8.0), isotropic_mm: float = 2.0
) -> np.ndarray:
    """Joints ``(n, 21, 3)`` displaced as a regression network displaces them (mm).

    Each digit's three distal joints move along its plane normal (``plane_normals (n, 5, 3)``)
    by N(0, σ²), σ drawn once per digit from ``sigma_mm``; every joint gets isotropic N(0, isotropic²).
    """
    joints = np.array(joints, float)
    n = joints.shape[0]
    noisy = joints + rng.normal(0.0, isotropic_mm, joints.shape) if isotropic_mm else joints
    if sigma_mm is not None:
        sigma = rng.uniform(*sigma_mm, size=len(cv.FINGERS))
        offset = rng.normal(0.0, 1.0, (n, len(cv.FINGERS), 3)) * sigma[:, None]
        noisy[:, cv.FINGER_CHAINS[:, 1:]] += offset[..., None] * plane_normals[:, :, None, :]
    return noisy
