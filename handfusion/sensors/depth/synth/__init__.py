"""Synthetic training and test frames for the depth network, from the simulator.

Each frame: a random user's hand (users ``>= FIRST_TRAIN_USER`` for training; ``0 ..
N_TEST_USERS - 1`` are held out for evaluation), a pose from the gesture library or drawn inside
the joint limits, a random viewpoint (palm or back towards the camera, tilted, rolled in the image
plane) at 300–700 mm, a forearm, distractors (a wall or a body behind, a table plane beside,
objects in front or in the hand) and sensor noise via :func:`handfusion.sim.depth.capture`.
Seeded: one ``numpy.random.Generator`` drives everything.

Cameras (``SceneConfig.cameras``): ``"sr305"`` (the default, the recipe of the shipped model) is
an SR300-like 320x240 camera or the SR305 (:data:`SR305`) with :class:`~handfusion.sim.depth.DepthNoise`;
``"random"`` draws per frame a sensor family and model of :data:`handfusion.camera.CAMERA_MODELS`,
a resolution from 320x240 to 1280x720 with jittered intrinsics, that family's noise model
(:mod:`handfusion.sim.depth.families`) with jittered parameters, a distance of 0.2–2.0 m within
the camera's range, and an egocentric (head-mounted, the arm entering from below or the side, a
desk underneath) or a third-person viewpoint (the arm reaching back to a torso and head behind
the hand, sometimes a desk), a forearm and upper arm leaving the image, and often a held
cylinder, box or ball (:func:`random_camera`, ``docs/simulator.md``); ``"mixed"`` draws per frame
which of the two (``random_share`` randomised).  ``backgrounds``: real depth
frames whose hand-free parts are composited behind the simulated hand.

Its parts, by concern: ``config`` (:class:`SceneConfig`, :class:`Frame`, the user split),
``scene`` (the hand and the image window every scene shares), ``frames`` (:func:`synth_frame`,
the SR300 / SR305 scenes), ``cameras`` (the randomised real cameras) and ``backgrounds`` (real
depth behind the hand).  The names below are the package's public ones.
"""

from .backgrounds import background_files, load_background
from .cameras import DISTANCE_MM, RESOLUTIONS, RandomCamera, random_camera
from .config import CAMERA_SETS, FIRST_CALIBRATION_USER, FIRST_TRAIN_USER, N_TEST_USERS, N_TRAIN_USERS, SR305, Frame, SceneConfig
from .frames import frame_rng, synth_frame
from .scene import window_intrinsics

__all__ = [
    "N_TEST_USERS",
    "FIRST_TRAIN_USER",
    "N_TRAIN_USERS",
    "FIRST_CALIBRATION_USER",
    "SR305",
    "CAMERA_SETS",
    "SceneConfig",
    "Frame",
    "window_intrinsics",
    "synth_frame",
    "frame_rng",
    "RESOLUTIONS",
    "DISTANCE_MM",
    "RandomCamera",
    "random_camera",
    "background_files",
    "load_background",
]
