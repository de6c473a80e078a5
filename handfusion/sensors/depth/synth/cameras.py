"""Randomised real cameras (``SceneConfig(cameras="random")``): :func:`random_camera` draws a
sensor family and model, a resolution and jittered intrinsics and that family's noise model, and
the frame builder here sets an egocentric or third-person scene for it: the arm entering the
image, a torso and head or a desk, and often a held cylinder, box or ball (``docs/simulator.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .... import conventions as cv
from ....camera import CAMERA_MODELS, CameraIntrinsics
from ....hand.kinematics import forward_kinematics
from ....hand.mapping import palm_centre
from ....hand.rotations import matrix_from_rotvec, rotvec_from_matrix
from ....sim.depth import ActiveStereoNoise, Occluder, SphereMesh, StructuredLightNoise, TimeOfFlightNoise, capture
from ....sim.motion import GESTURES
from .config import Frame, SceneConfig
from .scene import _MODELS, _articulation, _orientation, render_window

#: Resolutions a randomised camera may have: 320x240 to 1280x720 (the sensors' own modes and
#: their common down-scaled ones).
RESOLUTIONS = (
    (320, 240),
    (424, 240),
    (480, 270),
    (512, 424),
    (640, 360),
    (640, 480),
    (640, 576),
    (848, 480),
    (1024, 576),
    (1280, 720),
)
#: The distance range of the palm centre (mm) over both viewpoints.
DISTANCE_MM = (200.0, 2000.0)
_FAMILY_MODELS = {
    "structured_light": ("RealSense SR305", "RealSense SR300"),
    "active_stereo": ("RealSense D435", "RealSense D415"),
    "time_of_flight": ("Kinect v2", "Azure Kinect NFOV unbinned", "RealSense L515"),
}
_STEREO_BASELINE_MM = {"RealSense D435": 50.0, "RealSense D415": 55.0}


@dataclass(frozen=True)
class RandomCamera:
    """One draw of :func:`random_camera`: the model it imitates, its intrinsics and sensor effects."""

    model: str
    family: str
    intrinsics: CameraIntrinsics
    noise: object


def random_camera(rng: np.random.Generator) -> RandomCamera:
    """A camera of a random family (a third each) and model, resolution from :data:`RESOLUTIONS`,
    the model's horizontal field of view within ±6 %, fy/fx within ±2 %, the principal point off
    centre by N(0, 1 %) of the size, the model's depth unit and working range, and the family's
    noise model with parameters drawn about the published figures (``docs/cameras.md``)."""
    family = ("structured_light", "active_stereo", "time_of_flight")[int(rng.integers(3))]
    names = _FAMILY_MODELS[family]
    name = names[int(rng.integers(len(names)))]
    model = CAMERA_MODELS[name]
    w, h = RESOLUTIONS[int(rng.integers(len(RESOLUTIONS)))]
    nominal = model.intrinsics
    hfov = 2.0 * np.arctan(0.5 * nominal.width / nominal.fx) * rng.uniform(0.94, 1.06)
    fx = 0.5 * w / np.tan(0.5 * hfov)
    fy = fx * rng.uniform(0.98, 1.02)
    cx = 0.5 * (w - 1) + rng.normal(0.0, 0.01 * w)
    cy = 0.5 * (h - 1) + rng.normal(0.0, 0.01 * h)
    lo, hi = model.working_range_mm
    intr = CameraIntrinsics(
        w,
        h,
        float(fx),
        float(fy),
        float(cx),
        float(cy),
        nominal.depth_unit_mm,
        max(lo, 150.0),
        min(hi, 65535 * nominal.depth_unit_mm),
    )
    log_uniform = lambda a, b: float(np.exp(rng.uniform(np.log(a), np.log(b))))  # noqa: E731
    if family == "structured_light":
        noise = StructuredLightNoise(
            baseline_mm=rng.uniform(22.0, 40.0),
            projector_side=-1 if rng.random() < 0.8 else 1,
            erosion_mrad=rng.uniform(2.0, 8.0),
            erosion_jitter=rng.uniform(0.2, 0.8),
            sigma_base_mm=rng.uniform(0.03, 0.5),
            sigma_quadratic_mm=rng.uniform(0.1, 2.5),
            disparity_step_px=log_uniform(1 / 512, 1 / 32),
            dropout=rng.uniform(0.0, 0.005),
        )
    elif family == "active_stereo":
        noise = ActiveStereoNoise(
            baseline_mm=_STEREO_BASELINE_MM[name] * rng.uniform(0.95, 1.05),
            subpixel_rms_px=rng.uniform(0.05, 0.15),
            occluding_side=1 if rng.random() < 0.8 else -1,
            fattening_mrad=rng.uniform(1.0, 5.0),
            speckle_hole_share=rng.uniform(0.0, 0.03),
            speckle_size_px=rng.uniform(1.0, 3.0),
            disparity_step_px=log_uniform(1 / 64, 1 / 16),
            dropout=rng.uniform(0.0, 0.005),
        )
    else:
        noise = TimeOfFlightNoise(
            sigma_1m_mm=rng.uniform(0.8, 3.0),
            flying_pixel_share=rng.uniform(0.3, 1.0),
            flying_width_px=int(rng.integers(1, 3)),
            multipath_gain=rng.uniform(0.0, 0.5),
            multipath_cap_mm=rng.uniform(10.0, 30.0),
            reflectance=(rng.uniform(0.2, 0.6), 1.0),
            min_amplitude=rng.uniform(0.01, 0.05),
            dropout=rng.uniform(0.0, 0.005),
        )
    return RandomCamera(name, family, intr, noise)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _rotation_between(a, b) -> np.ndarray:
    """The smallest rotation taking unit ``a`` to unit ``b``."""
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        return matrix_from_rotvec(np.pi * _unit(np.cross(a, helper)))
    return matrix_from_rotvec(axis / s * np.arctan2(s, c))


def _grasp_articulation(rng: np.random.Generator, kind: str, size_mm: float) -> np.ndarray:
    """Fingers closed about an object of ``size_mm`` (its radius or half thickness): the grasp
    gesture, closer for smaller objects."""
    grasp = GESTURES["sphere_grasp" if kind == "sphere" else "cylinder_grasp"]
    rest = GESTURES["relaxed"]
    closure = np.clip(rng.uniform(0.8, 1.15) * (30.0 / size_mm) ** 0.35, 0.4, 1.35)
    pose = rest + closure * (grasp - rest) + rng.normal(0.0, 0.06, len(cv.ARTICULATION))
    return np.clip(pose, cv.DOF_LOWER[cv.ARTICULATION], cv.DOF_UPPER[cv.ARTICULATION])


def _held_object(rng: np.random.Generator, kind: str, palm, hand_rot, size_mm: float) -> Occluder:
    """An everyday object in the palm: ``kind`` "cylinder" (a capsule across the palm), "box" or "sphere"."""
    x, y, z = hand_rot[:, 0], hand_rot[:, 1], hand_rot[:, 2]
    gap = rng.uniform(6.0, 14.0)  # palm skin to the object's surface
    if kind == "sphere":
        return Occluder.sphere(palm + z * (size_mm + gap), size_mm)
    if kind == "cylinder":
        half = rng.uniform(35.0, 110.0)
        axis = _unit(x + rng.normal(0.0, 0.25, 3))
        c = palm + z * (size_mm + gap) + rng.normal(0.0, 8.0) * y
        return Occluder.capsule(c - half * axis, c + half * axis, size_mm)
    half = np.array([rng.uniform(30.0, 90.0), rng.uniform(20.0, 60.0), size_mm])
    return Occluder.box(palm + z * (size_mm + gap), half, hand_rot)


def _segment_clear_of_camera(a, b, radius: float, margin: float = 30.0) -> bool:
    """Whether the capsule ``a``-``b`` of ``radius`` keeps the camera (the origin) outside it, and in front."""
    d = b - a
    t = np.clip(-a @ d / max(d @ d, 1e-9), 0.0, 1.0)
    return float(np.linalg.norm(a + t * d)) > radius + margin and min(a[2], b[2]) > 0.0


def _synth_random_frame(rng: np.random.Generator, config: SceneConfig, window_offset, window_half_mm: float) -> Frame:
    """A frame with a :func:`random_camera` and a random egocentric or third-person set-up."""
    cam = random_camera(rng)
    intr = cam.intrinsics
    user = int(rng.integers(*config.users))
    model = _MODELS.get(user)
    egocentric = rng.random() < config.egocentric_share
    held = None
    if rng.random() < config.held_object_share:
        held = ("cylinder", "box", "sphere")[int(rng.integers(3))]
        size = {"cylinder": rng.uniform(15.0, 45.0), "box": rng.uniform(12.0, 45.0), "sphere": rng.uniform(20.0, 50.0)}[held]
    dofs = np.zeros(cv.N_DOF)
    dofs[cv.ARTICULATION] = _grasp_articulation(rng, held, size) if held else _articulation(rng)
    dofs[cv.WRIST_DOFS] = [rng.uniform(-0.7, 1.0), rng.uniform(-0.6, 0.15)]
    dofs[cv.GLOBAL_ROTATION] = rotvec_from_matrix(_orientation(rng))
    kin = forward_kinematics(dofs, model)
    palm0 = palm_centre(kin.centres, kin.rotations[cv.HAND], kin.translations[cv.HAND], model)
    wrist = SphereMesh.from_model(model).wrist_centres
    top = 0.5 * (kin.centres[wrist[0]] + kin.centres[wrist[1]])
    start = 0.5 * (kin.centres[wrist[2]] + kin.centres[wrist[3]])
    arm0 = _unit(start - top)  # the forearm's direction from the wrist (as render draws it)

    near, far = max(DISTANCE_MM[0], intr.min_depth_mm + 40.0), min(DISTANCE_MM[1], intr.max_depth_mm - 100.0)
    ego_range = (near, max(near + 50.0, min(650.0, far)))
    third_range = (max(near, 350.0), far)
    pitch = rng.uniform(np.radians(20.0), np.radians(75.0))  # egocentric: how far the head looks down
    up = np.array([0.0, -np.cos(pitch), -np.sin(pitch)])  # the world's up in the camera frame
    shoulder_side = 1.0 if rng.random() < 0.85 else -1.0  # right hands: mostly the right shoulder
    for _attempt in range(20):
        z = rng.uniform(*(ego_range if egocentric else third_range))
        u, v = rng.uniform(0.15, 0.85) * intr.width, rng.uniform(0.15, 0.85) * intr.height
        if egocentric:
            v = rng.uniform(0.2, 0.9) * intr.height
        x_over_z, y_over_z = intr.ray_slopes(u, v)
        target = np.array([x_over_z * z, y_over_z * z, z])
        if egocentric:  # the shoulder below and beside the head-mounted camera
            shoulder = np.array([shoulder_side * rng.uniform(130.0, 220.0), 0.0, 0.0]) - up * rng.uniform(220.0, 320.0)
            arm = _unit(_unit(shoulder - target) + rng.normal(0.0, 0.25, 3))
        else:  # reaching forward from a body behind the hand
            arm = _unit(np.array([-shoulder_side * rng.uniform(-0.4, 0.8), rng.uniform(0.0, 1.0), rng.uniform(0.4, 1.2)]))
        rot = matrix_from_rotvec(arm * rng.uniform(-np.pi, np.pi)) @ _rotation_between(arm0, arm)
        centres = (kin.centres - palm0) @ rot.T + target
        joints = (kin.joints - palm0) @ rot.T + target
        if not config.whole_hand_in_view:
            break
        uv = intr.project(joints)
        if np.all((uv[:, 0] >= 2) & (uv[:, 0] <= intr.width - 3) & (uv[:, 1] >= 2) & (uv[:, 1] <= intr.height - 3)):
            break
    palm = target
    hand_rot = rot @ kin.rotations[cv.HAND]
    forearm = float(rng.uniform(220.0, 300.0))
    elbow = 0.5 * (centres[wrist[2]] + centres[wrist[3]]) + forearm * arm
    occ: list[Occluder] = []
    if held:
        occ.append(_held_object(rng, held, palm, hand_rot, size))
    if egocentric:
        upper = shoulder
    else:
        upper = elbow + rng.uniform(250.0, 320.0) * _unit(np.array([-shoulder_side * 0.3, -1.0, 0.4]) + rng.normal(0.0, 0.3, 3))
    upper_r = rng.uniform(35.0, 50.0)
    if _segment_clear_of_camera(elbow, upper, upper_r):
        occ.append(Occluder.capsule(elbow, upper, upper_r))
    z_far = float(centres[:, 2].max())
    if not egocentric:  # torso and head behind the hand
        torso = np.array(
            [
                target[0] - shoulder_side * rng.uniform(0.0, 200.0),
                target[1] + rng.uniform(50.0, 250.0),
                z_far + rng.uniform(150.0, 450.0),
            ]
        )
        half = np.array([rng.uniform(150.0, 220.0), rng.uniform(220.0, 320.0), rng.uniform(80.0, 130.0)])
        occ.append(Occluder.box(torso + [0.0, 0.0, half[2]], half))
        if rng.random() < 0.8:
            occ.append(
                Occluder.sphere(
                    torso + [rng.normal(0.0, 30.0), -half[1] - rng.uniform(110.0, 150.0), half[2]], rng.uniform(85.0, 110.0)
                )
            )
        up = _unit(np.array([0.0, -1.0, 0.0]) + rng.normal(0.0, 0.15, 3))
    if egocentric or rng.random() < 0.4:  # a desk under the hand (resting on it, or above it)
        below = float(np.max((palm - centres) @ up + model.radii[: len(centres)]))
        point = palm - up * (below + (0.0 if rng.random() < 0.3 else rng.uniform(5.0, 250.0)))
        if float((0.0 - point) @ up) > 50.0:  # the camera is above the desk
            occ.append(Occluder.plane(point, up))
    if rng.random() < 0.1 and not config.whole_hand_in_view:  # something between the camera and the hand
        target_joint = joints[rng.integers(len(joints))]
        centre = target_joint * (1.0 - rng.uniform(30.0, 150.0) / np.linalg.norm(target_joint))
        occ.append(Occluder.sphere(centre + rng.normal(0.0, 25.0, 3) * [1, 1, 0], rng.uniform(12.0, 40.0)))
    intr, vis, exact = render_window(rng, config, centres, model, intr, occ, forearm, palm, window_offset, window_half_mm, z_far)
    depth = capture(exact, intr, rng, cam.noise)
    return Frame(depth, intr, joints, vis, palm, user, cam.model, "egocentric" if egocentric else "third_person", held or "")
