"""What an evaluation holds in memory: the summary pools one method at a time, MPJPE takes frames a
block at a time, a kept result holds no copies, and tracking loads none of the heavy libraries it
does not use.  Allocations are counted with tracemalloc (exact and repeatable, unlike the
resident size); the bounds are in units of the data's own size, with a wide margin."""

import pickle
import subprocess
import sys
import textwrap
import tracemalloc

import numpy as np
import pytest

from handfusion import conventions as cv
from handfusion.eval import metrics
from handfusion.eval.sessions import SessionResult, _kept_track, summarise
from handfusion.fusion.poses import METHODS, FusedTrack
from handfusion.scale import runner
from handfusion.sensors.depth.pose import DepthPose, DepthPoseSequence, KeptPose
from handfusion.sim.scenarios import PERIOD_KINDS


def _results(n: int, sessions: int = 3, seed: int = 0) -> list[SessionResult]:
    """Sessions of random poses with gaps (NaN ticks), the glove methods without joints."""
    rng = np.random.default_rng(seed)
    out = []
    for s in range(sessions):
        methods = {}
        for m in METHODS:
            d, j = rng.normal(size=(n, cv.N_DOF)), rng.normal(300.0, 50.0, (n, cv.N_HD_JOINTS, 3))
            d[rng.random(n) < 0.1], j[rng.random(n) < 0.2] = np.nan, np.nan
            if m in ("glove", "glove_calibrated"):
                j[:] = np.nan
            methods[m] = (d, j)
        z = lambda *shape: rng.normal(size=(n, *shape))  # noqa: E731
        track = FusedTrack(
            np.arange(n) / 60.0, *methods["fused"], z(cv.N_DOF), z(cv.N_HD_JOINTS), z(3), z(cv.N_HD_JOINTS), methods
        )
        out.append(
            SessionResult(
                f"s{s}",
                rng.integers(0, len(PERIOD_KINDS), n),
                rng.normal(300.0, 50.0, (n, cv.N_HD_JOINTS, 3)),
                rng.normal(size=(n, cv.N_DOF)),
                track,
            )
        )
    return out


def _traced_peak(fn, *args):
    tracemalloc.start()
    try:
        value = fn(*args)
        return value, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_the_summary_pools_one_method_at_a_time():
    results = _results(3000)
    one_method = 3 * 3000 * (cv.N_DOF + 3 * cv.N_HD_JOINTS) * 8  # bytes of one method's outputs, pooled
    summary, peak = _traced_peak(summarise, results)
    # The fused outputs, one other method's, the truth, and the metrics' copies of one of them:
    # about 4.7 units.  Pooling every method first (and aligning every frame at once) took 10; taking
    # each session's copy before pooling it and every frame's joint errors at once, 5.4.
    assert peak < 5.2 * one_method, peak / one_method
    assert set(summary["scenarios"]["all"]) == set(METHODS) and set(summary["like_for_like"]["all"]) == set(METHODS) - {"fused"}


def test_mpjpe_takes_frames_a_block_at_a_time_with_the_same_result():
    rng = np.random.default_rng(1)
    n = 20 * metrics._BLOCK_FRAMES + 17
    truth = rng.normal(300.0, 50.0, (n, cv.N_HD_JOINTS, 3))
    pred = truth + rng.normal(0.0, 5.0, truth.shape)
    pred[::7] = np.nan
    for mode, errors in (
        ("absolute", lambda: metrics.joint_errors(pred, truth)),
        ("root_relative", lambda: metrics.joint_errors(metrics.root_relative(pred), metrics.root_relative(truth))),
        ("procrustes", lambda: metrics.joint_errors(metrics.procrustes_align(pred, truth), truth)),
    ):
        e = errors()  # every frame at once
        assert np.array_equal(metrics.joint_errors(pred, truth), np.linalg.norm(pred - truth, axis=-1), equal_nan=True)
        value, peak = _traced_peak(metrics.mpjpe, pred, truth, mode)
        assert value == float(e[np.isfinite(e)].mean()), mode  # bit for bit: each frame's error is its own
        if mode == "procrustes":  # the errors and one block's temporaries; aligning every frame at once took 8x
            assert peak < 2 * pred.nbytes, peak / pred.nbytes
    frame = metrics.mpjpe(pred[1], truth[1], "procrustes")  # one frame, no leading axis
    assert frame == metrics.mpjpe(pred[1:2], truth[1:2], "procrustes")


def test_a_kept_result_shares_what_repeats_and_stores_no_nan_arrays():
    (result,) = _results(50, sessions=1)
    track = result.track
    kept = _kept_track(
        FusedTrack(
            track.timestamps,
            track.dofs.copy(),
            track.joints.copy(),
            track.dof_confidence,
            track.joint_confidence,
            track.shares,
            track.depth_confidence,
            track.methods,
            depth_poses=object(),
        )
    )
    assert kept.depth_poses is None
    # one buffer for the fused arrays and the fused method's (a read-only view each)
    assert np.shares_memory(kept.dofs, kept.methods["fused"][0]) and np.shares_memory(kept.joints, kept.methods["fused"][1])
    for m in METHODS:  # the same values, method by method
        for a, b in zip(kept.methods[m], track.methods[m]):
            np.testing.assert_array_equal(a, b)
    glove_joints = kept.methods["glove"][1]
    assert glove_joints.shape == (50, cv.N_HD_JOINTS, 3) and glove_joints.strides == (0, 0, 0)  # one NaN, viewed
    assert np.shares_memory(kept.methods["glove"][0], track.methods["glove"][0])  # partly finite: kept as it is
    # Sent to another process (pickled) it stays as lean: the NaN view and the shared arrays go once.
    sent = pickle.loads(pickle.dumps(kept, protocol=pickle.HIGHEST_PROTOCOL))
    assert np.shares_memory(sent.dofs, sent.methods["fused"][0]) and np.shares_memory(sent.joints, sent.methods["fused"][1])
    assert sent.methods["glove"][1].strides == (0, 0, 0) and np.isnan(sent.methods["glove"][1]).all()
    for m in METHODS:
        for a, b in zip(sent.methods[m], track.methods[m]):
            np.testing.assert_array_equal(a, b)
    for name in ("timestamps", "dof_confidence", "joint_confidence", "shares", "depth_confidence"):
        np.testing.assert_array_equal(getattr(sent, name), getattr(track, name))
    sizes = [a.nbytes for m in METHODS for a in kept.methods[m] if a.strides[0]] + [
        getattr(kept, f).nbytes for f in ("timestamps",)
    ]
    sizes += [getattr(kept, f).nbytes for f in ("dof_confidence", "joint_confidence", "shares", "depth_confidence")]
    assert len(pickle.dumps(kept, protocol=pickle.HIGHEST_PROTOCOL)) < 1.05 * sum(sizes)  # each buffer once


def test_joining_a_tracks_blocks_lets_each_go_once_joined():
    (result,) = _results(6000, sessions=1)
    whole = result.track
    fields = ("timestamps", "dofs", "joints", "dof_confidence", "joint_confidence", "shares", "depth_confidence")
    total = sum(getattr(whole, f).nbytes for f in fields) + sum(a.nbytes for arrays in whole.methods.values() for a in arrays)

    def blocks():
        cut = lambda a, i: np.array(a[i : i + 600])  # noqa: E731 - each block's own arrays, as tracking stacks them
        return [
            FusedTrack(
                *(cut(getattr(whole, f), i) for f in fields),
                {m: tuple(cut(a, i) for a in arrays) for m, arrays in whole.methods.items()},
            )
            for i in range(0, len(whole), 600)
        ]

    tracemalloc.start()
    try:
        parts = blocks()
        joined = FusedTrack.concatenate(parts)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert parts == []  # handed over
    assert peak < 1.3 * total, peak / total  # the blocks and the whole at once: 2
    for f in fields:
        np.testing.assert_array_equal(getattr(joined, f), getattr(whole, f))
    for m in METHODS:
        for a, b in zip(joined.methods[m], whole.methods[m]):
            np.testing.assert_array_equal(a, b)
    # Lean blocks (as tracking stacks them) join lean: the NaN views into one, the fused pose viewing the fused method.
    lean = whole.lean()
    joined = FusedTrack.concatenate([b.lean() for b in blocks()])
    assert joined.methods["glove"][1].strides == (0, 0, 0) and np.isnan(joined.methods["glove"][1]).all()
    assert np.shares_memory(joined.dofs, joined.methods["fused"][0]) == np.shares_memory(lean.dofs, lean.methods["fused"][0])
    for m in METHODS:
        for a, b in zip(joined.methods[m], whole.methods[m]):
            np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(joined.dofs, whole.dofs)


def test_a_worker_sends_a_result_as_its_arrays_buffers_without_copying_them():
    (result,) = _results(400, sessions=1)
    result = SessionResult(result.name, result.period, result.truth_joints, result.truth_dofs, _kept_track(result.track))
    head, buffers = runner._call_sent(lambda r: (r, 1.5), result)
    assert len(head) < 4000  # the arrays are not in the pickle
    assert any(np.shares_memory(b, result.truth_joints) for b in buffers)  # sent from where they are
    assert any(np.shares_memory(b, result.track.methods["depth"][1]) for b in buffers)
    back, seconds = runner._received((head, [b.copy() for b in buffers]))  # as received: other memory
    assert seconds == 1.5 and back.name == result.name
    np.testing.assert_array_equal(back.truth_joints, result.truth_joints)
    for m in METHODS:
        for a, b in zip(back.track.methods[m], result.track.methods[m]):
            np.testing.assert_array_equal(a, b)


def test_a_kept_depth_pose_holds_only_what_its_sequence_keeps():
    rng = np.random.default_rng(2)
    fit = np.zeros(10_000)  # stands for the model fit a pose carries
    poses = [
        DepthPose(
            rng.normal(size=(cv.N_HD_JOINTS, 3)), rng.random(cv.N_HD_JOINTS), True, {"network": 3.0, "total": 9.5}, fit=fit
        ),
        DepthPose(rng.normal(size=(cv.N_HD_JOINTS, 3)), rng.random(cv.N_HD_JOINTS), True, {}, network_joints=np.ones((21, 3))),
        DepthPose.not_found("hand lost"),
    ]
    kept = [KeptPose.of(p) for p in poses]
    assert not any(any(r is fit or isinstance(r, dict) for r in k) for k in kept)
    a, b = DepthPoseSequence.from_poses(poses), DepthPoseSequence.from_poses(kept)
    for name in ("joints", "confidence", "hand_found", "timings_ms", "reasons", "network_joints"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.timings_ms, [9.5, np.nan, np.nan])
    np.testing.assert_array_equal(b.network_joints[1], 1.0)


@pytest.mark.slow
def test_tracking_a_session_loads_no_simulator_training_or_plotting_library(tmp_path):
    session = tmp_path / "s.mcap"
    cmd = [sys.executable, "-m", "handfusion.cli"]
    assert subprocess.run([*cmd, "simulate", "-o", str(session), "--duration", "3", "--quiet"]).returncode == 0
    code = textwrap.dedent(
        f"""
        import sys
        from handfusion.fusion.batch import track_recording
        track = track_recording({str(session)!r})
        assert len(track) > 100, len(track)
        heavy = ("handfusion.sim", "torch", "matplotlib", "h5py", "dask", "distributed", "pandas", "rerun")
        print(sorted(m for m in sys.modules if m.split(".")[0] in heavy or m.startswith("handfusion.sim")))
        """
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "[]", run.stdout
