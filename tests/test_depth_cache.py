"""The depth-estimate cache of ``handfusion evaluate``: found again only for the same recording and settings."""

import os

import numpy as np

from handfusion import conventions as cv
from handfusion.eval.depth_cache import DepthPoseCache
from handfusion.sensors.depth.estimator import DepthPoseSequence


def _poses(n=7, seed=0) -> DepthPoseSequence:
    rng = np.random.default_rng(seed)
    return DepthPoseSequence(
        rng.normal(0, 100, (n, cv.N_HD_JOINTS, 3)),
        rng.uniform(0, 1, (n, cv.N_HD_JOINTS)),
        rng.uniform(size=n) > 0.3,
        rng.uniform(5, 9, n),
        network_joints=rng.normal(0, 100, (n, cv.N_HD_JOINTS, 3)),
    )


def test_kept_estimates_come_back_for_the_same_recording_only(tmp_path):
    recording = tmp_path / "session.mcap"
    recording.write_bytes(b"frames")
    cache = DepthPoseCache(tmp_path / "cache")
    assert cache.get(recording, 3) is None
    poses = _poses()
    assert cache.put(recording, 3, poses).exists()
    back = cache.get(recording, 3)
    for name in ("joints", "confidence", "hand_found", "timings_ms", "network_joints"):
        np.testing.assert_array_equal(getattr(back, name), getattr(poses, name))
    assert cache.get(recording, 5) is None  # another lost-hand search makes other estimates
    stat = recording.stat()
    os.utime(recording, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))  # the recording was rewritten
    assert cache.get(recording, 3) is None


def test_an_unwritable_or_damaged_cache_is_only_a_miss(tmp_path):
    recording = tmp_path / "session.mcap"
    recording.write_bytes(b"frames")
    blocked = tmp_path / "a file"
    blocked.write_text("not a folder")
    assert DepthPoseCache(blocked / "cache").put(recording, 3, _poses()) is None
    cache = DepthPoseCache(tmp_path / "cache")
    path = cache.put(recording, 3, _poses())
    path.write_bytes(b"garbage")
    assert cache.get(recording, 3) is None


def test_an_entry_without_the_networks_joints_is_a_miss_and_none_are_kept_as_the_joints(tmp_path):
    """The glove calibration learns from the network's joints: an entry that lacks them (written before
    they were kept) would rerun differently from a fresh estimate, so it is made again."""
    recording = tmp_path / "session.mcap"
    recording.write_bytes(b"frames")
    cache = DepthPoseCache(tmp_path / "cache")
    poses = _poses()
    cache.folder.mkdir(parents=True)
    np.savez(cache.path_for(recording, 3), **{k: getattr(poses, k) for k in ("joints", "confidence", "hand_found", "timings_ms")})
    assert cache.get(recording, 3) is None
    unfitted = DepthPoseSequence(poses.joints, poses.confidence, poses.hand_found, poses.timings_ms)  # no fit ran
    cache.put(recording, 3, unfitted)
    np.testing.assert_array_equal(cache.get(recording, 3).network_joints, poses.joints)


def test_a_change_to_a_shipped_runtime_file_or_export_is_a_miss(tmp_path, monkeypatch):
    """The tracker loads each shipped network's runtime file (refiner, calibration) and ONNX export:
    a refitted refiner alone must not find the estimates of the old one."""
    import handfusion.eval.depth_cache as dc

    files = {}
    for name in ("default", "mixed-cameras"):
        base = tmp_path / name / "model.pt"
        base.parent.mkdir()
        for suffix in (".pt", ".npz", ".onnx"):
            base.with_suffix(suffix).write_bytes(f"{name}{suffix}".encode())
        files[name] = base
    monkeypatch.setattr(dc, "weights_file", lambda name: files[name])
    recording = tmp_path / "session.mcap"
    recording.write_bytes(b"frames")
    cache = DepthPoseCache(tmp_path / "cache")

    def identity():
        dc._estimator_identity.cache_clear()
        return cache.path_for(recording, 3)

    first = identity()
    assert identity() == first
    for name, suffix in (("mixed-cameras", ".npz"), ("default", ".onnx"), ("default", ".npz")):
        files[name].with_suffix(suffix).write_bytes(b"refitted")
        changed = identity()
        assert changed != first, (name, suffix)
        first = changed
    dc._estimator_identity.cache_clear()
