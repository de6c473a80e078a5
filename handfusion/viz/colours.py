"""The supplement's Fig. 2 skeleton colour code, shared by the HTML report and the rerun viewer.

Depth joints are orange, shading to red as their confidence drops; the glove pose is green; the
fused pose is blue, light where it leaned on the glove and IMUs, dark where it leaned on depth;
the ground truth is grey.  Colours are RGB in [0, 1].
"""

from __future__ import annotations

import numpy as np

from .. import conventions as cv

DEPTH_ORANGE = np.array([1.0, 0.55, 0.0])
DEPTH_RED = np.array([0.8, 0.0, 0.0])
#: Depth joints at or above this confidence are drawn solid orange (supplement Fig. 2).
DEPTH_CONFIDENT = 0.3
GLOVE_GREEN = np.array([0.13, 0.63, 0.22])
FUSED_LIGHT = np.array([0.62, 0.82, 1.0])  # full bias to the glove pose
FUSED_DARK = np.array([0.03, 0.15, 0.5])  # full bias to the depth pose
TRUTH_GREY = np.array([0.55, 0.55, 0.55])

#: ``(23, 2)`` H_D joint pairs drawn as bones: wrist to each digit base, the knuckle line
#: (index to pinky bases) and each digit's chain.
BONES = np.concatenate(
    [
        np.stack([np.full(len(cv.FINGERS), cv.WRIST), cv.FINGER_CHAINS[:, 0]], axis=-1),
        np.stack([cv.FINGER_CHAINS[1:-1, 0], cv.FINGER_CHAINS[2:, 0]], axis=-1),
        np.stack([cv.FINGER_CHAINS[:, :-1], cv.FINGER_CHAINS[:, 1:]], axis=-1).reshape(-1, 2),
    ]
)
BONES.setflags(write=False)


def depth_colour(confidence) -> np.ndarray:
    """``(..., 3)`` RGB in [0, 1] of depth joints with ``confidence (...)`` in [0, 1].

    Solid orange at or above :data:`DEPTH_CONFIDENT`; below it, graded to red at 0.
    """
    c = np.clip(np.nan_to_num(np.asarray(confidence, float)), 0.0, 1.0)
    w = np.minimum(c / DEPTH_CONFIDENT, 1.0)[..., None]
    return DEPTH_RED + w * (DEPTH_ORANGE - DEPTH_RED)


def fused_colour(depth_share) -> np.ndarray:
    """``(..., 3)`` RGB of the fused pose by how much it leaned on depth (``depth_share (...)``).

    Light blue at 0 (all glove/IMU) to dark blue at 1 (all depth); NaN counts as 0.
    """
    s = np.clip(np.nan_to_num(np.asarray(depth_share, float)), 0.0, 1.0)[..., None]
    return FUSED_LIGHT + s * (FUSED_DARK - FUSED_LIGHT)
