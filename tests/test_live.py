"""The live pipeline: sources into a recording, the tracker and the sinks (record / track / replay)."""

from __future__ import annotations

import numpy as np
import pytest

from handfusion.devices.samples import Sample, SessionClock
from handfusion.fusion.batch import track_recording
from handfusion.fusion.tracker import Tracker
from handfusion.io.recording import read_recording
from handfusion.live.pipeline import Pipeline
from handfusion.live.replay import INPUT_STREAMS, RecordingSource
from handfusion.sim.session import SessionConfig, simulate_session


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("live") / "session.mcap"
    simulate_session(SessionConfig(duration_s=4.0, seed=3, user=1), path)
    return read_recording(path)


@pytest.fixture(scope="module")
def batch(session):
    return track_recording(session)


def make_tracker(metadata, rates):
    return Tracker.from_metadata(metadata, rates_hz=rates)


class Collect:
    def __init__(self):
        self.poses, self.closed = [], False

    def send(self, pose):
        self.poses.append(pose)

    def close(self):
        self.closed = True


class Broken(Collect):
    def send(self, pose):
        if len(self.poses) == 10:
            raise OSError("the receiver went away")
        super().send(pose)


def test_replay_through_the_pipeline_equals_the_batch_tracker_and_records_every_sample(session, batch, tmp_path):
    out, broken = Collect(), Broken()
    path = tmp_path / "again.mcap"
    summary = Pipeline([RecordingSource(session)], make_tracker=make_tracker, sinks=[broken, out], record_path=path).run()
    assert summary.ticks == len(batch) == len(out.poses)
    np.testing.assert_array_equal(np.array([p.joints for p in out.poses]), batch.joints)
    np.testing.assert_array_equal(np.array([p.dof_confidence for p in out.poses]), batch.dof_confidence)
    # The failing sink was paused after its errors, the other kept every pose, both were closed.
    assert len(broken.poses) == 10 and broken.closed and out.closed
    assert any("the receiver went away" in i for i in summary.issues)
    again = read_recording(path)
    assert again.complete and again.metadata["user"]["side"] == session.metadata["user"]["side"]
    assert "truth" not in again.metadata
    for name in INPUT_STREAMS:
        np.testing.assert_array_equal(again[name].timestamps, session[name].timestamps)
        for f in session[name].spec.fields:
            np.testing.assert_array_equal(again[name][f], session[name][f])
    assert summary.samples == {n: len(session[n]) for n in INPUT_STREAMS}


@pytest.mark.slow
def test_a_loop_running_behind_still_feeds_the_streams_in_time_order(session, batch):
    """Polled a source at a time with a second of samples queued in each (a loop running behind),
    the glove and IMUs must not get a second ahead of the camera: the poses stay the batch tracker's."""
    sources = [
        RecordingSource(session, batch_s=1.0, only=("glove", "imu/hand", "imu/forearm", "imu/upper_arm")),
        RecordingSource(session, batch_s=1.0, only=("depth",)),
    ]
    out = Collect()
    Pipeline(sources, make_tracker=make_tracker, sinks=[out]).run()
    np.testing.assert_array_equal(np.array([p.joints for p in out.poses]), batch.joints)


def test_realtime_replay_hands_on_no_sample_before_it_is_due(session):
    source = RecordingSource(session, realtime=True, speed=2.0)
    clock = SessionClock()
    source.start(clock)
    t0 = source._t[0]
    seen = 0
    while seen < 300:
        samples = source.poll(0.01)
        now = clock.now()
        for s in samples:
            assert s.timestamp - t0 <= now * 2.0 + 1e-9
        seen += len(samples)
    times = [s.timestamp for s in source.poll(0.0)]
    assert times == sorted(times)


@pytest.mark.slow
def test_a_source_that_cannot_be_recorded_loses_only_its_bad_samples(session, tmp_path):
    """A sample that does not fit its stream (a swapped device) is left out; the rest is kept."""
    from handfusion.devices.samples import Sample

    class Swapped(RecordingSource):
        def poll(self, timeout_s=0.0):
            out = super().poll(timeout_s)
            return [
                Sample(s.stream, s.timestamp, {"readings": s.fields["readings"][:30]})
                if s.stream == "glove" and s.timestamp > 2.0
                else s
                for s in out
            ]

    path = tmp_path / "swapped.mcap"
    summary = Pipeline([Swapped(session)], make_tracker=make_tracker, record_path=path).run()
    again = read_recording(path)
    assert again.complete
    glove_t = session["glove"].timestamps
    np.testing.assert_array_equal(again["glove"].timestamps, glove_t[glove_t <= 2.0])
    np.testing.assert_array_equal(again["depth"].timestamps, session["depth"].timestamps)
    assert any("glove" in i and "readings (30,)" in i and "not recorded" in i for i in summary.issues)
    assert summary.ticks > 0.9 * 4.0 * 60


@pytest.mark.slow
def test_kill_9_during_record_loses_at_most_the_last_second(session, tmp_path):
    """``record`` from emulated devices, killed with SIGKILL: the file opens and holds every sample
    the recorder had received one second before it was killed (it reports those counts once a second)."""
    import re
    import signal
    import subprocess
    import sys

    out = tmp_path / "killed.mcap"
    cmd = [sys.executable, "-m", "handfusion.cli", "record", "-s", f"emulate:{session.path}", "-o", str(out), "--duration", "30"]
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seconds = []
    try:
        for line in child.stdout:
            m = re.match(r"t\s+([\d.]+) s\s+(.*)", line)
            if m:
                counts = dict((k, int(v)) for k, v in re.findall(r"(\S+) (\d+)", m.group(2)))
                seconds.append((float(m.group(1)), counts))
            if len(seconds) == 3:
                child.send_signal(signal.SIGKILL)
                break
    finally:
        child.kill()
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL, "the recorder ended before it was killed"
    rec = read_recording(out)
    assert not rec.complete  # no summary: it was killed
    (t_before, before), (t_last, _) = seconds[-2], seconds[-1]
    assert t_last - t_before >= 0.99
    assert set(before) == set(INPUT_STREAMS)
    for name, n in before.items():
        assert len(rec[name]) >= n, f"{name}: {len(rec[name])} samples on disk, {n} received a second before the kill"
    # What is on disk is what the emulated devices sent, in order: a serial device's lines from when
    # the port was opened on, and some of the camera's frames (it skips frames, as a real one does).
    for name in ("glove", "imu/hand"):
        field = next(iter(rec[name].spec.fields))
        got, sent = rec[name][field][: before[name]], session[name][field]
        first = int(np.argmin(np.abs(sent - got[0]).reshape(len(sent), -1).max(axis=1)))
        assert first < 0.5 * len(got)
        np.testing.assert_allclose(got, sent[first : first + len(got)], rtol=1e-6)
    frames = session["depth"]["depth"].reshape(len(session["depth"]), -1)
    index = [int(np.flatnonzero((frames == f.reshape(-1)).all(axis=1))[0]) for f in rec["depth"]["depth"][: before["depth"]]]
    assert index == sorted(set(index))


def test_two_imu_boards_keep_every_placement_in_the_session_metadata():
    from handfusion.live.pipeline import session_metadata

    class Board:
        def __init__(self, name, segments):
            self.name = name
            self.metadata = {"imus": {"rate_hz": 100.0, "placements": [{"segment": s} for s in segments]}}

    meta = session_metadata([Board("a", ["hand"]), Board("b", ["forearm", "upper_arm"])], "left")
    assert [p["segment"] for p in meta["imus"]["placements"]] == ["hand", "forearm", "upper_arm"]
    assert meta["user"]["side"] == "left" and meta["sources"] == ["a", "b"]


class DepthCounter:
    """A tracker stand-in that keeps the timestamps of the depth frames it is given."""

    def __init__(self):
        self.depth, self.issues = [], []

    def push_glove(self, *args):
        return []

    def push_imu(self, *args):
        return []

    def push_depth(self, timestamp, depth):
        self.depth.append(timestamp)
        return []

    def finish(self):
        return []

    def calibration_state(self):
        return None


class Paced:
    """A source taken for a paced one (a device), handing over what it has at once."""

    realtime = True

    def __init__(self, source):
        self.source = source

    def __getattr__(self, name):
        return getattr(self.source, name)


def test_a_loop_running_behind_estimates_only_the_newest_depth_frame_and_records_them_all(session, tmp_path):
    from handfusion.live.pipeline import newest_depth_only

    def behind(newest_only: bool):
        # Batches of 0.1 s handed over at once, as a live loop finds them after a slow tick.
        source = Paced(RecordingSource(session, batch_s=0.1))
        tracker = DepthCounter()
        path = tmp_path / f"behind-{newest_only}.mcap"
        summary = Pipeline([source], make_tracker=lambda m, r: tracker, record_path=path, newest_depth_only=newest_only).run()
        return tracker.depth, summary, read_recording(path)

    stamps = session["depth"].timestamps
    given, summary, recorded = behind(True)
    assert 0 < len(given) < len(stamps) and summary.depth_skipped == len(stamps) - len(given)
    assert set(given) <= set(stamps) and given == sorted(given)
    assert given[-1] == stamps[-1]  # the newest of each batch: the last frame is never left out
    np.testing.assert_array_equal(recorded["depth"].timestamps, stamps)  # the recording has every frame
    assert "left unestimated" in summary.format()
    given, summary, _ = behind(False)
    assert given == list(stamps) and summary.depth_skipped == 0
    # The rule itself: every depth frame but the newest goes, nothing else.
    samples = [Sample("depth", 0.2, {}), Sample("glove", 0.1, {}), Sample("depth", 0.3, {}), Sample("depth", 0.1, {})]
    kept, skipped = newest_depth_only(samples)
    assert skipped == 2 and [(s.stream, s.timestamp) for s in kept] == [("glove", 0.1), ("depth", 0.3)]


def test_the_depth_estimates_of_a_run_give_its_poses_again_without_the_network(session, batch):
    assert batch.depth_poses is not None and len(batch.depth_poses.hand_found) == len(session["depth"].timestamps)
    again = track_recording(session, depth_poses=batch.depth_poses)
    assert again.depth_poses is None  # the poses were given, nothing was estimated
    np.testing.assert_array_equal(again.timestamps, batch.timestamps)
    np.testing.assert_allclose(again.joints, batch.joints, atol=1e-9)
    np.testing.assert_allclose(again.dofs, batch.dofs, atol=1e-9)
