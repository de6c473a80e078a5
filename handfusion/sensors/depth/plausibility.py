"""Plausibility of a camera and of a found hand: intrinsics that cannot be right, a hand of the
wrong size, joints at or past the image border.

:func:`camera_problem` says what is wrong with intrinsics (a frame is refused on it),
:func:`hand_size_ratio` against :data:`MIN_SIZE_RATIO` / :data:`MAX_SIZE_RATIO` turns a found hand
of an impossible scale into none, and :func:`in_view_weights` lowers the confidence of joints the
camera did not see.
"""

from __future__ import annotations

import numpy as np

from ...camera import CameraIntrinsics

#: Joints within this share of the image width of its border ramp down to confidence 0 at the border.
BORDER_MARGIN = 0.03


#: A found hand's phalanges against the template's (median ratio): outside these it is not a hand
#: at the scale the depth unit and intrinsics say (adult hands lie within about 0.8-1.25).
MIN_SIZE_RATIO, MAX_SIZE_RATIO = 0.5, 2.0


def hand_size_ratio(joints) -> float:
    """The median ratio of the phalange lengths of ``joints (21, 3)`` mm to the template hand's."""
    from ...hand.model import default_hand
    from ...hand.reconstruction import phalange_lengths_from_joints

    ratio = phalange_lengths_from_joints(np.asarray(joints, float)) / default_hand().phalange_lengths
    return float(np.median(ratio)) if np.all(np.isfinite(ratio)) else float("nan")


#: Horizontal fields of view (degrees) outside which intrinsics are taken for a mistake.
MIN_FOV_DEG, MAX_FOV_DEG = 5.0, 170.0


def camera_problem(intrinsics: CameraIntrinsics, whole_image: bool = True) -> str:
    """What is implausible about ``intrinsics`` ('' if nothing): a field of view outside 5-170
    degrees, or a principal point outside the image (intrinsics of another resolution); with
    ``whole_image=False`` (a window cut from a larger image, whose principal point may lie
    outside it) only one more than an image's size outside."""
    i = intrinsics
    k = 0.0 if whole_image else 1.0
    lo_u, hi_u, lo_v, hi_v = -0.5 - k * i.width, i.width - 0.5 + k * i.width, -0.5 - k * i.height, i.height - 0.5 + k * i.height
    if not (np.isfinite(i.cx) and np.isfinite(i.cy) and lo_u <= i.cx <= hi_u and lo_v <= i.cy <= hi_v):
        return (
            f"principal point ({i.cx:g}, {i.cy:g}) px lies {'outside' if whole_image else 'far outside'} the "
            f"{i.width}x{i.height} image: intrinsics of another resolution?"
        )
    fov = np.degrees(2.0 * np.arctan2(0.5 * i.width, i.fx)), np.degrees(2.0 * np.arctan2(0.5 * i.height, i.fy))
    if not all(MIN_FOV_DEG <= f <= MAX_FOV_DEG for f in fov):
        return (
            f"focal lengths fx={i.fx:g}, fy={i.fy:g} px give a {fov[0]:.3g}x{fov[1]:.3g} degree field of view "
            f"on {i.width}x{i.height} pixels (expected {MIN_FOV_DEG:g}-{MAX_FOV_DEG:g})"
        )
    return ""


def in_view_weights(joints, intrinsics: CameraIntrinsics, margin: float = BORDER_MARGIN) -> np.ndarray:
    """``(..., 21)`` in [0, 1] for ``joints (..., 21, 3)`` mm: how far each joint is seen, times how much
    of the hand is.

    A joint projecting at or beyond the image border (or behind the camera) was not seen: 0, rising
    linearly to 1 at ``margin`` x width inside.  A hand cut by the border is completed by the network
    with confidences it has not earned (leaving the view: 9 of 21 joints outside, 22 mm mean error at
    confidence 0.83), so every joint is also scaled by the mean of the hand's weights.
    """
    uv = intrinsics.project(joints)
    u, v = uv[..., 0], uv[..., 1]
    inside = np.minimum(np.minimum(u + 0.5, intrinsics.width - 0.5 - u), np.minimum(v + 0.5, intrinsics.height - 0.5 - v))
    per_joint = np.nan_to_num(np.clip(inside / (margin * intrinsics.width), 0.0, 1.0), nan=0.0)
    return per_joint * per_joint.mean(axis=-1, keepdims=True)
