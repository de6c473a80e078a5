"""Shipped networks tried in turn: the default network, then the mixed-cameras fine-tune where it finds no hand.

The default network is the more accurate on what it was trained for (an SR300/SR305-like camera in
front of an open hand at arm's length); the fine-tune finds the hand in about twice as many frames of
other cameras, distances, egocentric views and held objects, but is less accurate on the default's
ground (README, "Depth network on randomised real cameras").  So on the cameras the default was
trained for (:data:`DEFAULT_NATIVE_CAMERAS`: the SR305 and the SR300, at any resolution) the
default goes first and the fine-tune looks at the frames it finds nothing in: such a frame the
default finds a hand in is estimated exactly as by the default network alone.  On every other
camera the fine-tune, the more accurate there, goes first and the default looks at its misses.
(The network that found the hand in the last frame going first instead made the tracker's default
benchmark worse: the fine-tune, once it had found a hand the default had missed, kept it at its
lower accuracy; README.)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from functools import lru_cache

from ...camera import SR300, SR305, CameraIntrinsics
from .estimator import DepthPoseEstimator
from .pose import DepthPose
from .runtime import weights_file

#: The shipped networks of :meth:`DepthPoseCascade.default`, in the order they are tried on their cameras.
DEFAULT_CASCADE = ("default", "mixed-cameras")
#: The cameras the default network was trained on (``SceneConfig(cameras="sr305")``), per network of
#: :data:`DEFAULT_CASCADE` (empty: a network for any camera).
DEFAULT_NATIVE_CAMERAS = ((SR305.intrinsics, SR300.intrinsics), ())


class DepthPoseCascade:
    """Depth pose estimators tried in turn on each frame until one finds the hand (module docstring).

    ``estimators``: the :class:`~.estimator.DepthPoseEstimator` of each network; ``names``: theirs, as
    :attr:`DepthPose.network` gives them; ``native_cameras``: per network, the cameras it was trained
    for (:meth:`~handfusion.camera.CameraIntrinsics.same_optics` at any resolution; empty: any
    camera).  On a frame, the networks native to its camera go first, then those for any camera,
    then the rest, each group in the given order (:meth:`order`).  :meth:`estimate` is
    :meth:`DepthPoseEstimator.estimate`'s: its ``timings`` add up every network tried, and a frame
    none finds a hand in gets the reason of the first network tried."""

    def __init__(
        self,
        estimators: Sequence[DepthPoseEstimator],
        names: Sequence[str],
        native_cameras: Sequence[Sequence[CameraIntrinsics]] | None = None,
    ):
        if not estimators or len(estimators) != len(names):
            raise ValueError(f"DepthPoseCascade takes one name per estimator, got {len(estimators)} and {len(names)}")
        native = tuple(tuple(c) for c in native_cameras) if native_cameras is not None else ((),) * len(estimators)
        if len(native) != len(estimators):
            raise ValueError(f"DepthPoseCascade takes native cameras per estimator, got {len(native)} for {len(estimators)}")
        self.estimators, self.names, self.native_cameras = tuple(estimators), tuple(str(n) for n in names), native
        self._orders = {}

    def order(self, intrinsics) -> tuple[int, ...]:
        """The indices of the networks in the order they are tried on a frame of ``intrinsics``."""
        key = intrinsics if isinstance(intrinsics, CameraIntrinsics) else None
        cached = self._orders.get(key)
        if cached is None:

            def rank(k):
                cameras = self.native_cameras[k]
                if not cameras:
                    return 1
                return 0 if key is not None and any(c.same_optics(key) for c in cameras) else 2

            cached = tuple(sorted(range(len(self.estimators)), key=rank))
            if len(self._orders) >= 64:  # a stream has one camera; frames of many keep only the last few
                self._orders.clear()
            self._orders[key] = cached
        return cached

    @classmethod
    def default(cls) -> DepthPoseCascade:
        """The shipped networks of :data:`DEFAULT_CASCADE` (loaded once per process)."""
        return _default_cascade()

    @property
    def backend(self) -> str:
        """What runs the networks (the first network's, as :attr:`DepthPoseEstimator.backend`)."""
        return self.estimators[0].backend

    @property
    def backend_note(self) -> str:
        return self.estimators[0].backend_note

    @property
    def fit_model(self) -> bool:
        """Whether the sphere-mesh hand is fitted after the network by default (the first network's)."""
        return self.estimators[0].fit_model

    def estimate(
        self, depth, intrinsics, depth_unit_mm: float | None = None, previous: DepthPose | None = None, **kwargs
    ) -> DepthPose:
        """The hand in ``depth``, by the first network that finds it (see :meth:`DepthPoseEstimator.estimate`
        for the arguments); :attr:`DepthPose.network` names it."""
        first, timings = None, {}
        for k in self.order(intrinsics):
            pose = self.estimators[k].estimate(depth, intrinsics, depth_unit_mm, previous, **kwargs)
            for stage, ms in pose.timings.items():
                timings[stage] = timings.get(stage, 0.0) + ms
            if pose.hand_found:
                return replace(pose, network=self.names[k], timings=timings)
            first = pose if first is None else first
        return replace(first, timings=timings)

    # A recording's frames in order, each the last one's prior: the one estimator's, on :meth:`estimate`.
    estimate_batch = DepthPoseEstimator.estimate_batch
    estimate_recording = DepthPoseEstimator.estimate_recording


def load_estimator(weights=None) -> DepthPoseCascade | DepthPoseEstimator:
    """What a ``--weights`` value names: None, the shipped cascade (:meth:`DepthPoseCascade.default`);
    else that one model (a path, or a shipped model's name, :data:`~.runtime.SHIPPED_MODELS`)."""
    return DepthPoseCascade.default() if weights is None else DepthPoseEstimator.load(weights_file(weights))


@lru_cache(maxsize=1)
def _default_cascade() -> DepthPoseCascade:
    estimators = [
        DepthPoseEstimator.default() if name == "default" else DepthPoseEstimator.load(weights_file(name))
        for name in DEFAULT_CASCADE
    ]
    return DepthPoseCascade(estimators, DEFAULT_CASCADE, DEFAULT_NATIVE_CAMERAS)
