"""What a synthetic frame may contain and what one is: :class:`SceneConfig` (users, distances,
cameras, distractors, held objects, backgrounds; the test, random-camera test and calibration
sets) and :class:`Frame`.

It also owns the split of the simulated users into test, calibration and training users
(:data:`N_TEST_USERS`, :data:`FIRST_CALIBRATION_USER`, :data:`FIRST_TRAIN_USER`), so that no
set draws another's users.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ....camera import SR305 as _SR305_MODEL
from ....camera import CameraIntrinsics

#: Users ``0 .. N_TEST_USERS - 1`` never appear in training.
N_TEST_USERS = 20
FIRST_TRAIN_USER = 1000
N_TRAIN_USERS = 20000
#: Users of the confidence calibration set (neither training nor test users).
FIRST_CALIBRATION_USER = 500

#: An SR305 at 640x480 (the real frames' camera).
SR305 = _SR305_MODEL.intrinsics

#: What ``SceneConfig.cameras`` may name.
CAMERA_SETS = ("sr305", "random", "mixed")


@dataclass(frozen=True)
class SceneConfig:
    """What a synthetic frame may contain.

    Attributes:
        users: ``(first, stop)`` user indices to draw from.
        distance_mm: range of the palm centre's depth.
        occluders: allow objects in front of the hand and in it.
        distractors: allow walls and bodies behind the hand.
        tables: with ``distractors``, also table planes beside the hand (they reach towards the
            camera, so the hand is then not always the closest object).
        sr305_share: share of frames rendered with :data:`SR305` instead of the 320x240 SR300.
        whole_hand_in_view: redraw the viewpoint until every joint projects inside the image.
        cameras: ``"sr305"`` (SR300 / SR305 as above) or ``"random"`` (:func:`random_camera`; then
            ``distance_mm``, ``sr305_share``, ``distractors`` and ``tables`` are not used: the
            viewpoint sets the distance and the scene) or ``"mixed"`` (per frame one of the two,
            ``random_share`` of them randomised: a fine-tune that keeps the SR305 scenes in view).
        egocentric_share, held_object_share: with ``"random"``, the share of head-mounted views and
            of hands holding a cylinder, box or ball.
        backgrounds: 16-bit depth PNGs (``background_unit_mm`` per count) whose hand-free part is
            put behind the hand in ``background_share`` of the frames (:func:`load_background`).
    """

    users: tuple[int, int] = (FIRST_TRAIN_USER, FIRST_TRAIN_USER + N_TRAIN_USERS)
    distance_mm: tuple[float, float] = (300.0, 700.0)
    occluders: bool = True
    distractors: bool = True
    sr305_share: float = 0.25
    whole_hand_in_view: bool = False
    tables: bool = True
    cameras: str = "sr305"
    egocentric_share: float = 0.5
    held_object_share: float = 0.4
    backgrounds: tuple[str, ...] = ()
    background_unit_mm: float = 0.125
    background_share: float = 0.5
    random_share: float = 0.5

    def __post_init__(self):
        if self.cameras not in CAMERA_SETS:
            raise ValueError(f"SceneConfig.cameras must be one of {CAMERA_SETS}, got {self.cameras!r}")
        for name in ("egocentric_share", "held_object_share", "background_share", "sr305_share", "random_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"SceneConfig.{name} must be a share in [0, 1], got {getattr(self, name)}")
        object.__setattr__(self, "backgrounds", tuple(str(b) for b in self.backgrounds))

    @classmethod
    def test(cls) -> SceneConfig:
        """The held-out test set: unseen users, the whole hand in view and nothing in front of it (a
        wall or a body may stand behind), 320x240, 300–700 mm."""
        return cls(
            users=(0, N_TEST_USERS), occluders=False, distractors=True, sr305_share=0.0, whole_hand_in_view=True, tables=False
        )

    @classmethod
    def test_random(cls) -> SceneConfig:
        """The held-out set of real-camera conditions: unseen users, randomised cameras, half of the
        views egocentric, 40 % of the hands holding an object, the whole hand in the image."""
        return cls(users=(0, N_TEST_USERS), whole_hand_in_view=True, cameras="random")

    @classmethod
    def calibration(cls) -> SceneConfig:
        """Confidence calibration frames: users seen neither in training nor in the test."""
        return cls(users=(FIRST_CALIBRATION_USER, FIRST_TRAIN_USER))


@dataclass(frozen=True)
class Frame:
    """One synthetic frame: ``depth (H, W)`` uint16 counts, its intrinsics, ``joints (21, 3)`` mm,
    ``visibility (21,)`` bool, ``palm (3,)`` mm (Eq. 4), ``user`` index; with randomised cameras
    also the ``camera`` model's name, the ``view`` ("egocentric" or "third_person") and the
    ``held`` object ("cylinder", "box", "sphere" or "")."""

    depth: np.ndarray
    intrinsics: CameraIntrinsics
    joints: np.ndarray
    visibility: np.ndarray
    palm: np.ndarray
    user: int
    camera: str = ""
    view: str = ""
    held: str = ""
