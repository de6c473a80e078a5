"""The shipped networks tried in turn (:class:`DepthPoseCascade`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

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


@pytest.mark.parametrize("index", [3, 6, 32])
def test_the_shipped_cascade_is_the_default_network_where_it_finds_the_hand_else_the_fine_tune(index):
    cascade = load_estimator()
    assert isinstance(cascade, DepthPoseCascade) and cascade.names == DEFAULT_CASCADE
    frame = synth_frame(frame_rng(12345, index), SceneConfig.test_random())
    pose = cascade.estimate(frame.depth, frame.intrinsics)
    default = DepthPoseEstimator.default().estimate(frame.depth, frame.intrinsics)
    if default.hand_found:
        expected, name = default, "default"
    else:
        expected = load_estimator("mixed-cameras").estimate(frame.depth, frame.intrinsics)
        name = "mixed-cameras" if expected.hand_found else ""
    assert pose.hand_found == expected.hand_found and pose.network == name
    np.testing.assert_array_equal(pose.joints, expected.joints)
    np.testing.assert_array_equal(pose.confidence, expected.confidence)
