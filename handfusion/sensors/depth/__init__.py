"""Hand pose from one depth frame: dense 3D regression (Wan et al., CVPR 2018) with a confidence per joint.

``DepthPoseEstimator.default().estimate(depth, intrinsics)`` -> :class:`DepthPose` (H_D joints in
mm, camera frame; confidence in [0, 1] per joint).  Torch is imported on first use.
"""

from __future__ import annotations

__all__ = ["DepthPose", "DepthPoseEstimator", "DEFAULT_WEIGHTS"]


def __getattr__(name):
    if name in __all__:
        from . import estimator

        return getattr(estimator, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
