"""The frame builder: :func:`synth_frame` draws one frame for a :class:`SceneConfig` (the SR300 /
SR305 scenes here: distance, distractors, occluders and noise; randomised cameras in
``cameras``), and :func:`frame_rng` seeds frame ``i`` of a set independently of batching.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .... import conventions as cv
from ....camera import CameraIntrinsics
from ....hand.kinematics import forward_kinematics
from ....hand.mapping import palm_centre
from ....hand.rotations import rotvec_from_matrix
from ....sim.depth import DepthNoise, Occluder, capture
from .cameras import _synth_random_frame
from .config import SR305, Frame, SceneConfig
from .scene import _MODELS, _articulation, _orientation, render_window


def _noise(rng: np.random.Generator) -> DepthNoise:
    return DepthNoise(
        sigma_base_mm=rng.uniform(0.3, 1.0),
        sigma_quadratic_mm=rng.uniform(1.5, 4.0),
        lateral_sigma_px=rng.uniform(0.2, 0.8),
        edge_dropout=rng.uniform(0.2, 0.7),
        dropout=rng.uniform(0.0, 0.01),
    )


def _scene_objects(rng, centres, joints, palm, hand_rot, config: SceneConfig) -> list[Occluder]:
    occ = []
    z_far = float(centres[:, 2].max())
    if config.distractors:
        u = rng.random()
        if u < 0.3:  # a wall behind
            n = np.array([rng.normal(0, 0.2), rng.normal(0, 0.2), -1.0])
            occ.append(Occluder.plane([0.0, 0.0, z_far + rng.uniform(60.0, 400.0)], n))
        elif u < 0.5:  # a torso behind
            centre = palm + np.array([rng.normal(0, 120.0), rng.normal(100.0, 100.0), 0.0])
            centre[2] = z_far + rng.uniform(120.0, 400.0)
            occ.append(Occluder.box(centre, (rng.uniform(150, 220), rng.uniform(200, 300), 100.0)))
        if rng.random() < 0.3 and config.tables:  # a table top or a surface beside the hand, facing it
            a = rng.uniform(0, 2 * np.pi)
            d = np.array([np.cos(a), np.sin(a), rng.normal(0.0, 0.3)])
            d /= np.linalg.norm(d)
            reach = float(((centres - palm) @ d).max()) + 12.0 + rng.uniform(5.0, 100.0)
            point = palm + reach * d
            if float(-point @ -d) > 0:  # the camera is on the hand's side of the plane
                occ.append(Occluder.plane(point, -d))
    if config.occluders:
        u = rng.random()
        if u < 0.15:  # a ball or a pen in front of part of the hand
            target = joints[rng.integers(len(joints))]
            gap = rng.uniform(30.0, 150.0)
            centre = target * (1.0 - gap / np.linalg.norm(target)) + rng.normal(0.0, 25.0, 3) * [1, 1, 0]
            if rng.random() < 0.5:
                occ.append(Occluder.sphere(centre, rng.uniform(12.0, 35.0)))
            else:
                a = rng.uniform(0, np.pi)
                half = rng.uniform(40.0, 90.0) * np.array([np.cos(a), np.sin(a), 0.0])
                occ.append(Occluder.capsule(centre - half, centre + half, rng.uniform(5.0, 15.0)))
        elif u < 0.25:  # an object held in the palm
            radius = rng.uniform(20.0, 40.0)
            occ.append(Occluder.sphere(palm + hand_rot[:, 2] * (radius + 12.0), radius))
    return occ


def synth_frame(
    rng: np.random.Generator, config: SceneConfig = SceneConfig(), window_offset=None, window_half_mm: float = 125.0
) -> Frame:
    """One random frame (see the module docstring).

    With ``window_offset (3,)`` mm only the window of the image that the cube of ``window_half_mm``
    about ``palm + window_offset`` projects to is rendered (much faster for training crops);
    the frame's intrinsics are then that window's.
    """
    if config.cameras == "mixed":  # one draw picks the frame's camera set; the frame then draws as that set's would
        config = replace(config, cameras="random" if rng.random() < config.random_share else "sr305")
    if config.cameras == "random":
        return _synth_random_frame(rng, config, window_offset, window_half_mm)
    intr = SR305 if rng.random() < config.sr305_share else CameraIntrinsics.sr300_like()
    user = int(rng.integers(*config.users))
    model = _MODELS.get(user)
    dofs = np.zeros(cv.N_DOF)
    dofs[cv.ARTICULATION] = _articulation(rng)
    dofs[cv.WRIST_DOFS] = [rng.uniform(-0.7, 1.0), rng.uniform(-0.6, 0.15)]
    rot = _orientation(rng)
    dofs[cv.GLOBAL_ROTATION] = rotvec_from_matrix(rot)
    kin = forward_kinematics(dofs, model)
    palm0 = palm_centre(kin.centres, kin.rotations[cv.HAND], kin.translations[cv.HAND], model)
    for _ in range(20):
        z = rng.uniform(*config.distance_mm)
        u, v = rng.uniform(0.15, 0.85) * intr.width, rng.uniform(0.15, 0.85) * intr.height
        x_over_z, y_over_z = intr.ray_slopes(u, v)
        target = np.array([x_over_z * z, y_over_z * z, z])
        shift = target - palm0
        joints = kin.joints + shift
        if not config.whole_hand_in_view:
            break
        uv = intr.project(joints)
        if np.all((uv[:, 0] >= 2) & (uv[:, 0] <= intr.width - 3) & (uv[:, 1] >= 2) & (uv[:, 1] <= intr.height - 3)):
            break
    centres = kin.centres + shift
    palm = palm0 + shift
    occ = _scene_objects(rng, centres, joints, palm, kin.rotations[cv.HAND], config)
    forearm = float(rng.uniform(150.0, 450.0))
    z_far = float(centres[:, 2].max())
    intr, vis, exact = render_window(rng, config, centres, model, intr, occ, forearm, palm, window_offset, window_half_mm, z_far)
    depth = capture(exact, intr, rng, _noise(rng))
    return Frame(depth, intr, joints, vis, palm, user)


def frame_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of frame ``index`` of the set seeded ``seed`` (frames independent of batching)."""
    return np.random.default_rng([seed, index])
