"""The shipped networks tried in turn (:class:`DepthPoseCascade`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from handfusion.camera import D435, SR300, SR305
from handfusion.sensors.depth.cascade import DEFAULT_CASCADE, DepthPoseCascade, load_estimator
from handfusion.sensors.depth.estimator import DepthPoseEstimator
from handfusion.sensors.depth.pose import DepthPose
from handfusion.sensors.depth.synth.config import SceneConfig
from handfusion.sensors.depth.synth.frames import frame_rng, synth_frame


class _Recorded:
    """An estimator that finds the hand or not as told, and notes each call's ``previous``."""

    def __init__(self, finds: bool, ms: float):
        self.finds, self.ms, self.calls = finds, ms, []

    def estimate(self, depth, intrinsics, depth_unit_mm=None, previous=None, **kwargs):
        self.calls.append(previous)
        timings = {"network": self.ms, "total": self.ms}
        if not self.finds:
            return DepthPose.not_found(f"not confident ({self.ms:g})", timings)
        return DepthPose(np.full((21, 3), self.ms), np.ones(21), True, timings)


def test_the_first_network_to_find_the_hand_gives_the_pose_and_every_try_counts_in_the_time():
    a, b = _Recorded(False, 3.0), _Recorded(True, 5.0)
    pose = DepthPoseCascade([a, b], ["a", "b"]).estimate(np.zeros((4, 4)), None)
    assert pose.hand_found and pose.network == "b"
    np.testing.assert_array_equal(pose.joints, np.full((21, 3), 5.0))
    assert pose.timings == {"network": 8.0, "total": 8.0}
    assert len(a.calls) == len(b.calls) == 1


def test_a_found_hand_stops_the_cascade_and_every_frame_starts_with_the_first_network():
    a, b = _Recorded(True, 3.0), _Recorded(True, 5.0)
    cascade = DepthPoseCascade([a, b], ["a", "b"])
    assert cascade.estimate(np.zeros((4, 4)), None).network == "a" and not b.calls
    previous = replace(cascade.estimate(np.zeros((4, 4)), None), network="b")
    assert cascade.estimate(np.zeros((4, 4)), None, previous=previous).network == "a"
    assert a.calls[-1] is previous and not b.calls  # the last pose is each network's prior


def test_a_sequence_of_frames_is_tracked_through_the_cascade():
    a, b = _Recorded(False, 3.0), _Recorded(True, 5.0)
    seq = DepthPoseCascade([a, b], ["a", "b"]).estimate_batch(np.zeros((3, 4, 4)), None)
    assert seq.hand_found.tolist() == [True, True, True]
    assert len(a.calls) == len(b.calls) == 3 and b.calls[0] is None and b.calls[1].network == "b"


def test_a_frame_no_network_finds_a_hand_in_keeps_the_first_networks_reason():
    a, b = _Recorded(False, 3.0), _Recorded(False, 5.0)
    pose = DepthPoseCascade([a, b], ["a", "b"]).estimate(np.zeros((4, 4)), None)
    assert not pose.hand_found and pose.network == "" and pose.reason == "not confident (3)"
    assert pose.timings["total"] == 8.0
    with pytest.raises(ValueError, match="one name per estimator"):
        DepthPoseCascade([a, b], ["a"])


def test_the_networks_native_to_the_frames_camera_go_first_then_those_for_any_camera():
    native, general = _Recorded(True, 3.0), _Recorded(True, 5.0)
    cascade = DepthPoseCascade([native, general], ["sr305", "any"], [(SR305.intrinsics,), ()])
    assert cascade.order(SR305.intrinsics) == (0, 1)
    assert cascade.order(SR305.intrinsics.scaled(320, 240)) == (0, 1)  # the same optics at another resolution
    assert cascade.order(D435.intrinsics) == (1, 0)
    assert cascade.order(None) == (1, 0)  # not a camera: none is native to it
    assert cascade.estimate(np.zeros((4, 4)), D435.intrinsics).network == "any" and not native.calls
    assert cascade.estimate(np.zeros((4, 4)), SR305.intrinsics).network == "sr305" and len(general.calls) == 1
    # Without native cameras every network is for any camera: the given order everywhere.
    assert DepthPoseCascade([native, general], ["a", "b"]).order(D435.intrinsics) == (0, 1)
    with pytest.raises(ValueError, match="native cameras per estimator"):
        DepthPoseCascade([native, general], ["a", "b"], [()])


def test_same_optics_is_one_camera_at_any_resolution_and_nothing_else():
    sr305 = SR305.intrinsics
    assert sr305.same_optics(sr305) and sr305.same_optics(sr305.scaled(320, 240)) and sr305.scaled(1280, 960).same_optics(sr305)
    assert SR300.intrinsics.same_optics(SR300.intrinsics.scaled(320, 240))
    assert not sr305.same_optics(SR300.intrinsics)  # 4:3 both, another focal length (68 against 58 degrees)
    assert not sr305.same_optics(sr305.scaled(640, 360))  # another aspect ratio
    assert not sr305.same_optics(replace(sr305, cx=sr305.cx + 40.0))  # the principal point 6 % of the width off
    assert sr305.same_optics(replace(sr305, fx=sr305.fx * 1.02))  # within the 3 % of the default tolerance
    assert not sr305.same_optics(replace(sr305, fx=sr305.fx * 1.02), rel_tol=0.01)
    assert not sr305.same_optics(D435.intrinsics) and not D435.intrinsics.same_optics(sr305)


@pytest.mark.parametrize("cameras, index", [("random", 3), ("random", 6), ("random", 32), ("sr305", 5)])
def test_the_shipped_cascade_is_the_first_network_to_find_the_hand_in_the_order_of_the_frames_camera(cameras, index):
    """On the default network's own cameras (the SR305, the SR300) it goes first and a frame it finds a
    hand in is exactly its estimate; on other cameras the fine-tune goes first."""
    cascade = load_estimator()
    assert isinstance(cascade, DepthPoseCascade) and cascade.names == DEFAULT_CASCADE
    frame = synth_frame(frame_rng(12345, index), SceneConfig.test() if cameras == "sr305" else SceneConfig.test_random())
    native = any(c.same_optics(frame.intrinsics) for c in (SR305.intrinsics, SR300.intrinsics))
    order = ("default", "mixed-cameras") if native else ("mixed-cameras", "default")
    assert cascade.order(frame.intrinsics) == tuple(DEFAULT_CASCADE.index(n) for n in order)
    if cameras == "sr305":
        assert native
    pose = cascade.estimate(frame.depth, frame.intrinsics)
    expected, name = None, ""
    for n in order:
        alone = DepthPoseEstimator.default() if n == "default" else load_estimator(n)
        expected = alone.estimate(frame.depth, frame.intrinsics)
        if expected.hand_found:
            name = n
            break
    assert pose.hand_found == expected.hand_found and pose.network == name
    np.testing.assert_array_equal(pose.joints, expected.joints)
    np.testing.assert_array_equal(pose.confidence, expected.confidence)
