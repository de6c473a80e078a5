"""Sensor trouble (handfusion.sim.faults) through the tracker: each sensor drops out, stalls, sends NaN
or garbage, its clock jumps, its samples come late or twice; poses keep coming with honest confidences.

Every faulted run is compared with the same session without faults (the baseline), window by window,
and with the simulated truth.
"""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from handfusion import conventions as cv
from handfusion.fusion.options import CalibrationOptions, ImuOptions, TimingOptions, TrackerOptions
from handfusion.fusion.poses import FusedTrack
from handfusion.fusion.tracker import Tracker
from handfusion.hand.rotations import matrix_from_rotvec
from handfusion.io.recording import read_recording
from handfusion.sensors.depth.estimator import DepthPose, DepthPoseSequence
from handfusion.sim.faults import FULL_SCALE, Fault, FaultError, Feed, StreamSamples, streams_from_recording
from handfusion.sim.scenarios import Scenario
from handfusion.sim.session import SessionConfig, simulate_session

SESSION_S = 14.0
HZ = 30.0  # output ticks per second (half the default: half the cost, the same rules)
OPTIONS = TrackerOptions(
    timing=TimingOptions(output_hz=HZ),
    imu=ImuOptions(init_s=3.0),
    calibration=CalibrationOptions(imu_refit_s=2.0),
    keep_modalities=False,
)
DEPTH, GLOVE, IMU = 0, 1, 2  # columns of FusedPose.shares
IMU_BACK_S = 3.3  # an IMU gap restarts its AHRS, which reports no confidence for about 3 s

# The faulted runs: each holds faults far enough apart that the tracker is back to normal between them.
RUNS = {
    "baseline": (),
    "glove": tuple(
        Fault("glove", kind, start, 0.8, **p)
        for kind, start, p in (
            ("nan", 2.5, {}),
            ("garbage", 4.0, {}),
            ("stall", 5.5, {}),
            ("dropout", 7.0, {}),
            ("garbage", 8.5, {"mode": "uniform"}),
        )
    ),
    "depth": tuple(
        Fault("depth", kind, start, 0.8, **p)
        for kind, start, p in (
            ("dropout", 4.5, {}),
            ("stall", 6.0, {}),
            ("nan", 7.5, {}),
            ("garbage", 9.0, {}),
            ("garbage", 10.5, {"mode": "uniform"}),
        )
    ),
    "imu_a": (Fault("imu", "nan", 4.5, 0.6), Fault("imu", "garbage", 9.2, 0.6, mode="uniform")),
    "imu_b": (Fault("imu", "garbage", 4.5, 0.6, mode="saturated"), Fault("imu", "stall", 9.2, 0.6)),
    "imu_c": (Fault("imu", "dropout", 4.5, 0.6), Fault("imu", "garbage", 9.2, 0.6)),
    "clocks": (
        Fault("glove", "clock_jump", 3.0, 1.2, offset_s=3.0),
        Fault("depth", "clock_jump", 4.8, 1.2),
        Fault("glove", "clock_backwards", 6.6, 1.2),
        Fault("depth", "clock_backwards", 8.4, 1.2, offset_s=1.0),
        Fault("imu/hand", "clock_jump", 10.2, 1.0, offset_s=30.0),
    ),
    "late": (
        Fault("glove", "late", 2.5, 2.0),
        Fault("glove", "duplicate", 5.0, 2.0),
        Fault("depth", "late", 2.5, 2.0),
        Fault("depth", "duplicate", 5.0, 2.0, fraction=0.5),
        Fault("imu", "late", 7.5, 2.0, delay_s=0.05),
        Fault("imu", "duplicate", 10.0, 2.0, delay_s=0.02),
    ),
}
KEEP_MODALITIES = ("baseline", "depth")  # runs that also report the glove + IMU pose on its own


def _fault(run: str, stream: str, kind: str, mode: str = "bits") -> Fault:
    return next(f for f in RUNS[run] if f.stream == stream and f.kind == kind and f.params.get("mode", "bits") == mode)


@pytest.fixture(scope="module", autouse=True)
def one_blas_thread():
    """The tracker's matrix products are small: on a shared, loaded machine a second BLAS thread only waits
    for a core (one thread runs this module about 2.5x faster).  Restored afterwards."""
    import ctypes
    import re

    found = (
        re.findall(r"(/\S*scipy_openblas\S*\.so\S*)", Path("/proc/self/maps").read_text())
        if Path("/proc/self/maps").exists()
        else []
    )
    lib = ctypes.CDLL(found[0]) if found else None
    if lib is None or not hasattr(lib, "scipy_openblas_set_num_threads64_"):
        yield
        return
    before = lib.scipy_openblas_get_num_threads64_()
    lib.scipy_openblas_set_num_threads64_(1)
    yield
    lib.scipy_openblas_set_num_threads64_(before)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("faults") / "visible.mcap"
    simulate_session(SessionConfig(scenario=Scenario.from_name("visible", SESSION_S), seed=3, user=1), path)
    return read_recording(path)


@pytest.fixture(scope="module")
def streams(session):
    """The session's streams with depth-network-like poses: the truth plus 5 mm noise per axis, a
    little less confident where a joint is hidden, no hand where most are (confident enough throughout
    to calibrate the IMU arm chain, so that its gate against the camera is on)."""
    truth = session["truth/depth"]
    seen = np.asarray(truth["visibility"], bool)
    found = seen.mean(axis=1) > 0.4
    joints = np.asarray(truth["joints"], float) + np.random.default_rng(7).normal(0.0, 5.0, truth["joints"].shape)
    joints[~found] = np.nan
    confidence = np.where(found[:, None], np.where(seen, 0.95, 0.85), 0.0)
    return streams_from_recording(session, DepthPoseSequence(joints, confidence, found, np.zeros(len(found))))


class Run:
    """One feed through a tracker: the track, when each tick came out, its error against the truth."""

    def __init__(self, session, streams, faults, keep_modalities=False):
        self.feed = Feed.from_streams(streams, faults, seed=11, latency_s=0.012, imu_packet=4)
        self.tracker = Tracker.for_recording(session, options=dataclasses.replace(OPTIONS, keep_modalities=keep_modalities))
        poses, self.emitted_s = self.feed.push(self.tracker, DepthPose)
        self.track = FusedTrack.from_poses(poses + self.tracker.finish())
        truth = session["truth/glove"]
        k = np.clip(np.searchsorted(truth.timestamps, self.track.timestamps - 1e-9), 0, len(truth) - 1)
        self.truth, self.truth_dofs = np.asarray(truth["joints"], float)[k], np.asarray(truth["dofs"], float)[k]
        self.error_mm = np.linalg.norm(self.track.joints - self.truth, axis=-1).mean(axis=1)

    def at(self, start: float, stop: float) -> np.ndarray:
        return (self.track.timestamps >= start) & (self.track.timestamps < stop)


@pytest.fixture(scope="module")
def runs(session, streams):
    cache = {}

    def get(name: str) -> Run:
        if name not in cache:
            cache[name] = Run(session, streams, RUNS[name], keep_modalities=name in KEEP_MODALITIES)
        return cache[name]

    return get


# --------------------------------------------------------------------------- every run


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in RUNS if n != "baseline"])
def test_poses_keep_coming_at_the_output_rate_with_finite_values(runs, name):
    run, base = runs(name), runs("baseline")
    track = run.track
    # One pose per tick of the grid, none skipped, none repeated (a clock resync may add a tick or two at the end).
    assert abs(len(track) - len(base.track)) <= 2
    np.testing.assert_allclose(np.diff(track.timestamps), 1.0 / HZ, atol=1e-9)
    assert track.timestamps[0] == base.track.timestamps[0]
    for values in (track.joints, track.dofs, track.dof_confidence, track.joint_confidence, track.shares):
        assert np.isfinite(values).all()
    assert np.all((track.dof_confidence >= 0) & (track.dof_confidence <= 1))
    total = track.shares.sum(axis=1)
    assert np.all(np.isclose(total, 1.0) | (total == 0))
    # Against the truth: honest, i.e. where the pose is far off the tracker says it is unsure (the global
    # confidence bounds every joint's), and mostly as close as without faults.
    assert np.all(track.dof_confidence[run.error_mm > 30.0, 0] < 0.5)
    # (The clock faults' run is the closest: 1.03 mm above the baseline's median with VQF, 0.99 with imufusion.)
    assert np.median(run.error_mm) < np.median(base.error_mm) + 1.1


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in RUNS if n != "baseline"])
def test_no_tick_comes_before_its_samples_nor_long_after(runs, name):
    """Neither fast-forward (ticks fused before their time has come) nor a freeze (ticks held back)."""
    run = runs(name)
    lag = run.emitted_s - run.track.timestamps[: len(run.emitted_s)]
    assert lag.min() > -0.02  # a tick is fused once the streams have reached it (latency jitter 12 ms)
    assert lag.max() < OPTIONS.timing.stale_s + 0.1  # at most stale_s (0.1 s) waiting for a silent stream


# --------------------------------------------------------------------------- glove


@pytest.mark.slow
@pytest.mark.parametrize("kind, mode", [("nan", "bits"), ("garbage", "bits"), ("stall", "bits"), ("dropout", "bits")])
def test_glove_trouble_lowers_the_glove_share_and_its_dofs_confidence(runs, kind, mode):
    fault = _fault("glove", "glove", kind, mode)
    run, base = runs("glove"), runs("baseline")
    during = run.at(fault.start_s + 0.1, fault.end_s)
    after = run.at(fault.end_s + 0.1, fault.end_s + 0.6)
    art = np.asarray(cv.ARTICULATION)
    assert base.track.shares[during, GLOVE].mean() > 0.3
    assert run.track.shares[during, GLOVE].mean() < 0.1 * base.track.shares[during, GLOVE].mean()
    conf, base_conf = run.track.dof_confidence[during][:, art].mean(), base.track.dof_confidence[during][:, art].mean()
    assert conf < base_conf - 0.2
    # Back after the fault.  The hand-over spreads the step over a few tenths of a second: right
    # after it the angles are still off, and the confidence says so; then both are back.
    assert run.track.shares[after, GLOVE].mean() > 0.8 * base.track.shares[after, GLOVE].mean()
    first, settled = run.at(fault.end_s, fault.end_s + 0.1), run.at(fault.end_s + 0.35, fault.end_s + 0.65)
    angle_error = lambda r, sel: np.abs(r.track.dofs[sel][:, art] - r.truth_dofs[sel][:, art]).mean()  # noqa: E731
    if angle_error(run, first) > 2.0 * angle_error(base, first):
        assert run.track.dof_confidence[first][:, art].mean() < base.track.dof_confidence[first][:, art].mean() - 0.2
    assert run.track.dof_confidence[settled][:, art].mean() > base.track.dof_confidence[settled][:, art].mean() - 0.05
    # The camera carries the fingers meanwhile.
    assert run.error_mm[during].mean() < base.error_mm[during].mean() + 3.0


@pytest.mark.slow
def test_plausible_glove_garbage_stays_bounded(runs):
    """Uniform values within the glove's range cannot be told from readings; the fused fingers still
    stay near the truth because the camera's angles are merged with the glove's."""
    fault = _fault("glove", "glove", "garbage", "uniform")
    run, base = runs("glove"), runs("baseline")
    during = run.at(fault.start_s, fault.end_s)
    assert run.error_mm[during].mean() < base.error_mm[during].mean() + 6.0


# --------------------------------------------------------------------------- depth


@pytest.mark.slow
@pytest.mark.parametrize(
    "kind, mode", [("dropout", "bits"), ("stall", "bits"), ("nan", "bits"), ("garbage", "bits"), ("garbage", "uniform")]
)
def test_depth_trouble_hands_over_to_the_glove_and_imus(runs, kind, mode):
    fault = _fault("depth", "depth", kind, mode)
    run, base = runs("depth"), runs("baseline")
    # A stalled camera's first two repeats pass for frames (3 identical frames: frozen).
    during = run.at(fault.start_s + 0.12, fault.end_s)
    before, after = run.at(fault.start_s - 0.7, fault.start_s), run.at(fault.end_s + 0.2, fault.end_s + 0.7)
    track = run.track
    assert track.shares[before, DEPTH].mean() > 0.1
    assert np.all(track.shares[during, DEPTH] == 0)
    assert track.dof_confidence[during, 0].mean() < base.track.dof_confidence[during, 0].mean()
    # Back (the IMUs take over more of the global pose once their arm chain is calibrated, mid-session).
    back = min(track.shares[before, DEPTH].mean(), base.track.shares[after, DEPTH].mean())
    assert track.shares[after, DEPTH].mean() > 0.5 * back
    # The fused pose is no worse than the glove and the IMUs give on their own meanwhile.
    glove_imu = np.linalg.norm(track.methods["glove_imu"][1] - run.truth, axis=-1).mean(axis=1)
    assert np.isfinite(glove_imu[during]).all()
    assert run.error_mm[during].mean() < glove_imu[during].mean() + 1.0


@pytest.mark.slow
def test_depth_garbage_is_named_not_used(runs):
    tracker = runs("depth").tracker
    assert tracker.depth_implausible > 0
    assert any("depth" in i and "palm" in i for i in tracker.issues)
    assert any("depth" in i and "frozen" in i for i in tracker.issues)


# --------------------------------------------------------------------------- IMUs


@pytest.mark.slow
@pytest.mark.parametrize(
    "run_name, kind, mode",
    [
        ("imu_a", "nan", "bits"),
        ("imu_a", "garbage", "uniform"),
        ("imu_b", "garbage", "saturated"),
        ("imu_b", "stall", "bits"),
        ("imu_c", "dropout", "bits"),
        ("imu_c", "garbage", "bits"),
    ],
)
def test_imu_trouble_lowers_the_global_confidence_without_a_jump(runs, run_name, kind, mode):
    fault = _fault(run_name, "imu", kind, mode)
    run, base = runs(run_name), runs("baseline")
    # The AHRS holds its last orientation across a gap up to max_gap_s (0.25 s), and a frozen IMU passes
    # for two samples.
    during = run.at(fault.start_s + 0.3, fault.end_s)
    track = run.track
    assert track.shares[run.at(fault.start_s - 0.6, fault.start_s), IMU].mean() > 0.1
    assert np.all(track.shares[during, IMU] == 0)
    assert track.dof_confidence[during, 0].mean() < base.track.dof_confidence[during, 0].mean()
    # No jump in the fault nor when the IMUs come back: per tick, the wrist moves no more than a hand does
    # (2 m/s), the hand turns no more than the camera's palm alone jitters (35 degrees), and the hand's
    # orientation stays near the truth.
    around = run.at(fault.start_s - 0.2, fault.end_s + IMU_BACK_S + 0.6)
    step_mm = np.linalg.norm(np.diff(track.dofs[around, :3], axis=0), axis=1)
    assert step_mm.max() < 2000.0 / HZ
    rot = matrix_from_rotvec(track.dofs[around, 3:6])
    assert np.degrees(_angle(rot[1:], rot[:-1]).max()) < 35.0
    off = np.degrees(_angle(rot, matrix_from_rotvec(run.truth_dofs[around, 3:6])))
    assert off.mean() < 12.0 and off.max() < 30.0
    assert run.error_mm[around].max() < 30.0
    # Once the AHRS has restarted, the IMUs are back where they were.
    before, back = run.at(fault.start_s - 0.6, fault.start_s), run.at(fault.end_s + IMU_BACK_S, fault.end_s + IMU_BACK_S + 0.6)
    assert track.shares[back, IMU].mean() > 0.5 * track.shares[before, IMU].mean()


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(n,)`` rad between rotations ``a`` and ``b`` ``(n, 3, 3)``."""
    return np.arccos(np.clip((np.einsum("nij,nij->n", a, b) - 1.0) / 2.0, -1.0, 1.0))


@pytest.mark.slow
def test_imu_garbage_is_named(runs):
    issues = runs("imu_c").tracker.issues
    assert {s for s in ("hand", "forearm", "upper_arm") if any(f"imu/{s}: implausible" in i for i in issues)} == {
        "hand",
        "forearm",
        "upper_arm",
    }


# --------------------------------------------------------------------------- clocks


@pytest.mark.slow
@pytest.mark.parametrize(
    "stream, kind", [("glove", "clock_jump"), ("depth", "clock_jump"), ("glove", "clock_backwards"), ("depth", "clock_backwards")]
)
def test_a_jumping_clock_is_resynchronised_and_the_stream_used_again(runs, stream, kind):
    fault = _fault("clocks", stream, kind)
    run, base = runs("clocks"), runs("baseline")
    column = GLOVE if stream == "glove" else DEPTH
    # Out of line for resync_s (0.5 s) of its own clock, then back in use while its clock is still off.
    resynced = run.at(fault.start_s + OPTIONS.admission.resync_s + 0.1, fault.end_s)
    assert run.track.shares[resynced, column].mean() > 0.8 * base.track.shares[resynced, column].mean()
    after = run.at(fault.end_s + OPTIONS.admission.resync_s + 0.1, fault.end_s + 1.1)
    assert run.track.shares[after, column].mean() > 0.8 * base.track.shares[after, column].mean()
    # The other streams' output goes on meanwhile.
    window = run.at(fault.start_s, fault.end_s + 1.0)
    other = DEPTH if stream == "glove" else GLOVE
    assert run.track.shares[window, other].mean() > 0.5 * base.track.shares[window, other].mean()


@pytest.mark.slow
def test_every_clock_jump_is_counted_and_named(runs):
    tracker = runs("clocks").tracker
    # Each fault's clock leaves the session clock and comes back to it: two resynchronisations.
    assert tracker.clock_resyncs == 2 * len(RUNS["clocks"])
    assert {s for s in ("glove", "depth", "imu/hand") if any(i.startswith(f"{s}: clock jumped") for i in tracker.issues)} == {
        "glove",
        "depth",
        "imu/hand",
    }


def test_a_silence_of_every_stream_is_skipped_not_filled_with_ticks():
    """A glove that stops for 1000 s: no 60,000 ticks of nothing when it comes back, nor for a time of 1e300 s."""
    tracker = Tracker(options=OPTIONS)
    rng = np.random.default_rng(0)
    poses = []
    for start in (0.0, 1000.0):
        for t in start + np.arange(30) / 30.0:
            poses += tracker.push_glove(t, rng.uniform(40.0, 60.0, tracker.glove_model.n_sensors))
    poses += tracker.push_glove(1e300, np.full(tracker.glove_model.n_sensors, 50.0))
    t = np.array([p.timestamp for p in poses + tracker.finish()])
    # Each second of samples gives its ticks (the first also those until stale_s after its last sample).
    first, second = t[t < 500], t[t > 500]
    assert len(first) == round((29 / 30 + OPTIONS.timing.stale_s) * HZ) + 1 and first.max() <= 1.0 + OPTIONS.timing.stale_s
    np.testing.assert_allclose(second, 1000.0 + np.arange(len(second)) / HZ)
    assert len(second) == round(29 / 30 * HZ) + 1
    assert tracker.gaps_skipped == 1 and any("no samples from 0.97 to 1000.00 s" in i for i in tracker.issues)
    assert tracker.late_samples == 1  # the time beyond 1e10 s


# --------------------------------------------------------------------------- late and repeated samples


@pytest.mark.slow
def test_late_and_repeated_samples_are_dropped_and_counted(runs):
    run, base = runs("late"), runs("baseline")
    expected = run.feed.out_of_order()  # deliveries not after every earlier one of their stream
    assert expected > 100
    assert run.tracker.late_samples == expected
    assert run.tracker.clock_resyncs == 0
    # Nothing else changes: a late sample is one the tick already did without.
    np.testing.assert_allclose(run.track.shares.mean(axis=0), base.track.shares.mean(axis=0), atol=0.05)
    assert run.error_mm.mean() < base.error_mm.mean() + 0.5


# --------------------------------------------------------------------------- the fault objects


def _toy_streams() -> dict[str, StreamSamples]:
    t = np.arange(100) / 50.0
    rng = np.random.default_rng(0)
    return {
        "glove": StreamSamples("glove", t, {"readings": rng.uniform(20, 80, (100, 4)).astype(np.float32)}),
        "imu/hand": StreamSamples("imu/hand", t, {k: rng.normal(0, 1, (100, 3)) for k in ("gyro", "accel", "mag")}),
        "depth": StreamSamples("depth", t[::2], {"depth": rng.integers(0, 4000, (50, 4, 5)).astype(np.uint16)}),
    }


def test_a_feed_is_deterministic_from_its_seed():
    faults = [
        Fault("glove", "garbage", 0.5, 0.5),
        Fault("imu", "late", 0.2, 1.0),
        Fault("depth", "duplicate", 0.0, 1.0, fraction=0.5),
    ]
    a, b, c = (Feed.from_streams(_toy_streams(), faults, seed=s, latency_s=0.01) for s in (4, 4, 5))
    for name in ("stream", "row", "timestamps", "arrival_s"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.fields["glove"]["readings"], b.fields["glove"]["readings"])
    assert not np.array_equal(a.fields["glove"]["readings"], c.fields["glove"]["readings"], equal_nan=True)
    assert np.all(np.diff(a.arrival_s) >= 0)


def test_each_fault_does_what_it_says():
    streams = _toy_streams()
    t = streams["glove"].timestamps
    hit = (t >= 0.5) & (t < 0.9)
    clean = Feed.from_streams(streams)
    assert len(clean) == 100 + 100 + 50 and clean.out_of_order() == 0

    def glove(fault):
        feed = Feed.from_streams(streams, [fault], seed=1)
        mine = feed.stream == feed.names.index("glove")
        return feed, feed.fields["glove"]["readings"], feed.timestamps[mine], feed.row[mine]

    _, _, stamps, _ = glove(Fault("glove", "dropout", 0.5, 0.4))
    np.testing.assert_array_equal(stamps, t[~hit])
    _, values, _, _ = glove(Fault("glove", "stall", 0.5, 0.4))
    assert np.all(values[hit] == streams["glove"].fields["readings"][np.flatnonzero(hit)[0] - 1])
    _, values, _, _ = glove(Fault("glove", "nan", 0.5, 0.4))
    assert np.isnan(values[hit]).all() and np.isfinite(values[~hit]).all()
    _, values, _, _ = glove(Fault("glove", "garbage", 0.5, 0.4, mode="saturated"))
    assert np.all(values[hit] == FULL_SCALE["readings"][1])
    _, values, _, _ = glove(Fault("glove", "garbage", 0.5, 0.4, mode="uniform", low=1.0, high=2.0))
    assert np.all((values[hit] >= 1.0) & (values[hit] <= 2.0))
    _, _, stamps, _ = glove(Fault("glove", "clock_jump", 0.5, 0.4, offset_s=3.0))
    np.testing.assert_allclose(stamps - t, np.where(hit, 3.0, 0.0))
    _, _, stamps, _ = glove(Fault("glove", "clock_backwards", 0.5, math.inf))
    np.testing.assert_allclose(stamps - t, np.where(t >= 0.5, -2.0, 0.0))
    feed, _, stamps, rows = glove(Fault("glove", "duplicate", 0.5, 0.4))
    assert len(stamps) == 100 + hit.sum() and feed.out_of_order() == hit.sum()
    np.testing.assert_array_equal(np.bincount(rows, minlength=100), np.where(hit, 2, 1))
    feed, _, stamps, _ = glove(Fault("glove", "late", 0.5, 0.4, delay_s=0.11, fraction=1.0))
    # All of them 0.11 s late: the last 5 (0.1 s at 50 Hz) come after the first sample on time.
    assert feed.out_of_order() == 5
    np.testing.assert_array_equal(np.sort(stamps), t)
    # Integer fields get 0 for NaN (no depth return); IMU faults hit every IMU named "imu".
    depth = Feed.from_streams(streams, [Fault("depth", "nan", 0.0, 0.5)]).fields["depth"]["depth"]
    assert np.all(depth[:13] == 0) and depth[13:].any()
    assert np.isnan(Feed.from_streams(streams, [Fault("imu", "nan", 0.0, 0.5)]).fields["imu/hand"]["gyro"][:25]).all()


def test_a_shifted_stream_keeps_its_samples():
    s = _toy_streams()["imu/hand"]
    moved = s.shifted(60.0)
    np.testing.assert_allclose(moved.timestamps, s.timestamps + 60.0)
    assert moved.fields is s.fields


def test_bad_faults_are_named():
    with pytest.raises(FaultError, match="kind"):
        Fault("glove", "meltdown", 0.0)
    with pytest.raises(FaultError, match="stream"):
        Fault("camera", "nan", 0.0)
    with pytest.raises(FaultError, match="offset"):
        Fault("glove", "nan", 0.0, 1.0, offset_s=2.0)
    with pytest.raises(FaultError, match="duration"):
        Fault("glove", "nan", 0.0, -1.0)
    with pytest.raises(FaultError, match="mode"):
        Fault("glove", "garbage", 0.0, mode="loud")
    with pytest.raises(FaultError, match="no depth"):
        Feed.from_streams({"glove": _toy_streams()["glove"]}, [Fault("depth", "nan", 0.0)])
