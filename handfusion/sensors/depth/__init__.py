"""Hand pose from one depth frame: dense 3D regression (Wan et al., CVPR 2018) with a confidence per joint.

``DepthPoseCascade.default().estimate(depth, intrinsics)`` -> :class:`DepthPose` (H_D joints in
mm, camera frame; confidence in [0, 1] per joint): both shipped networks in turn, the one for the
frame's camera first (the shipped network on SR300/SR305 frames, the mixed-cameras fine-tune on
others; :mod:`.cascade`); ``DepthPoseEstimator.default()`` is the shipped network alone.  Torch is imported on first use.
"""

from __future__ import annotations

__all__ = ["DepthPose", "DepthPoseCascade", "DepthPoseEstimator", "DEFAULT_WEIGHTS"]


def __getattr__(name):
    if name == "DepthPoseCascade":
        from .cascade import DepthPoseCascade

        return DepthPoseCascade
    if name in __all__:
        from . import estimator

        return getattr(estimator, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
