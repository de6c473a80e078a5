"""The parts every synthetic scene shares: the user's hand model (cached per user), the drawn
articulation and hand orientation, the window of the image to render about a crop, and rendering
that window with its background (:func:`render_window`).
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from .... import conventions as cv
from ....camera import CameraIntrinsics
from ....hand.rotations import matrix_from_rotvec, rotation_y, rotation_z
from ....sim.depth import joint_visibility, render
from ....sim.motion import GESTURES, PALM_TO_CAMERA, couple_dip_to_pip, random_key_poses
from ....sim.users import User
from .backgrounds import _with_background
from .config import SceneConfig


class _ModelCache:
    def __init__(self, size: int = 512):
        self.size = size
        self.models: OrderedDict = OrderedDict()

    def get(self, index: int):
        m = self.models.get(index)
        if m is None:
            m = User.from_index(index).hand_model()
            self.models[index] = m
            if len(self.models) > self.size:
                self.models.popitem(last=False)
        else:
            self.models.move_to_end(index)
        return m


_MODELS = _ModelCache()


def _articulation(rng: np.random.Generator) -> np.ndarray:
    names = list(GESTURES)
    pick = rng.random()
    if pick < 0.5:
        pose = GESTURES[names[rng.integers(len(names))]] + rng.normal(0.0, 0.08, len(cv.ARTICULATION))
        pose = couple_dip_to_pip(pose, rng, 0.03)
    elif pick < 0.8:
        pose = random_key_poses(1, rng)[0]
    else:
        a = GESTURES[names[rng.integers(len(names))]]
        pose = a + rng.uniform() * (random_key_poses(1, rng)[0] - a)
    return np.clip(pose, cv.DOF_LOWER[cv.ARTICULATION], cv.DOF_UPPER[cv.ARTICULATION])


def _orientation(rng: np.random.Generator) -> np.ndarray:
    """Hand-frame rotation in the camera: palm or back towards it, tilted, rolled."""
    base = PALM_TO_CAMERA @ rotation_y(np.pi) if rng.random() < 0.25 else PALM_TO_CAMERA
    phi = rng.uniform(0.0, 2 * np.pi)
    tilt = min(abs(rng.normal(0.0, np.radians(35.0))), np.radians(75.0))
    tilt_r = matrix_from_rotvec(tilt * np.array([np.cos(phi), np.sin(phi), 0.0]))
    roll = rng.normal(0.0, np.radians(45.0)) if rng.random() < 0.7 else rng.uniform(-np.pi, np.pi)
    return rotation_z(roll) @ tilt_r @ base


def window_intrinsics(intr: CameraIntrinsics, centre, half_mm: float, margin_px: int = 3) -> CameraIntrinsics:
    """The part of ``intr``'s image that the cube of ``half_mm`` about ``centre (3,)`` projects to
    (clipped to the image): the same camera with a smaller image and a shifted principal point."""
    c = np.asarray(centre, float)
    u, v = intr.fx * c[0] / c[2] + intr.cx, intr.fy * c[1] / c[2] + intr.cy
    ru, rv = intr.fx * half_mm / c[2] + margin_px, intr.fy * half_mm / c[2] + margin_px
    u0, u1 = int(np.clip(np.floor(u - ru), 0, intr.width - 1)), int(np.clip(np.ceil(u + ru), 0, intr.width - 1))
    v0, v1 = int(np.clip(np.floor(v - rv), 0, intr.height - 1)), int(np.clip(np.ceil(v + rv), 0, intr.height - 1))
    return CameraIntrinsics(
        u1 - u0 + 1,
        v1 - v0 + 1,
        intr.fx,
        intr.fy,
        intr.cx - u0,
        intr.cy - v0,
        intr.depth_unit_mm,
        intr.min_depth_mm,
        intr.max_depth_mm,
    )


def render_window(
    rng: np.random.Generator,
    config: SceneConfig,
    centres,
    model,
    intr: CameraIntrinsics,
    occluders,
    forearm_mm: float,
    palm,
    window_offset,
    window_half_mm: float,
    z_far_mm: float,
):
    """The scene rendered in the image window of the cube of ``window_half_mm`` about ``palm +
    window_offset`` (the whole image when ``window_offset`` is None or the window lies behind the
    camera), a real background behind it when ``config.backgrounds``: ``(intrinsics of what was
    rendered, joint visibility (21,), exact depth (H, W) mm)``, the sensor noise still to add."""
    full = intr
    if window_offset is not None and palm[2] + window_offset[2] > 50.0:
        intr = window_intrinsics(intr, palm + np.asarray(window_offset, float), window_half_mm)
    result = render(centres, model, intr, occluders, forearm_mm)
    vis = joint_visibility(centres, model, intr, result=result)
    exact = result.depth_mm
    if config.backgrounds:
        exact = _with_background(rng, config, exact, intr, full, z_far_mm)
    return intr, vis, exact
