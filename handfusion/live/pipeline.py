"""Sources → (recording) → tracker → sinks: the loop behind ``record``, ``track`` and ``replay``.

One :class:`Pipeline` polls every source in turn, writes each sample to the recording as it
arrives (crash-safe: a killed process loses at most the writer's flush interval), feeds the
tracker and hands every fused pose to the sinks.  A source in trouble only lowers what it
contributes (the tracker holds a silent stream back for ``stale_s`` at most); a sink that fails
is paused and retried later (:class:`~handfusion.sinks.base.Fanout`); neither stops the loop.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..devices.samples import Sample, SessionClock, SourceStatus
from ..fusion.poses import CalibrationState
from ..io.recording.writer import RecordingWriter
from ..sinks.base import Fanout
from ..wearable import SEGMENTS

_IMU = {f"imu/{s}": s for s in SEGMENTS}


def newest_depth_only(samples) -> tuple[list, int]:
    """``samples`` without every depth frame but the newest, and how many were left out.

    A live loop that falls behind finds several frames waiting; the depth network is most of a
    tick's cost, so it estimates the newest only and catches up (the recording keeps them all)."""
    depth = [k for k, s in enumerate(samples) if s.stream == "depth"]
    if len(depth) < 2:
        return list(samples), 0
    newest = max(depth, key=lambda k: samples[k].timestamp)
    return [s for k, s in enumerate(samples) if s.stream != "depth" or k == newest], len(depth) - 1


def feed(tracker, samples, issues: list | None = None) -> list:
    """Push ``samples`` (any interleaving of streams, each stream in time order) into ``tracker`` in
    time order; returns the fused poses of the ticks they completed.

    Time order across streams matters when the loop runs behind: fed a source at a time, a second
    of glove samples ahead of the depth frames of that second would make the camera look silent
    (stale) and its frames late.  An IMU's samples between two glove or depth samples go in as one
    chunk (the AHRS runs faster on arrays).  A sample the tracker refuses is named in ``issues``.
    """
    poses, pending = [], {}

    def push(call, stream, *args):
        try:
            return call(*args)
        except ValueError as exc:  # a sample the tracker cannot take: the loop goes on without it
            if issues is not None and (message := f"{stream}: samples not tracked ({exc})") not in issues:
                issues.append(message)
            return []

    def flush():
        out = []
        for stream, run in pending.items():
            out += push(
                tracker.push_imu,
                stream,
                _IMU[stream],
                np.array([r.timestamp for r in run]),
                *(np.array([r.fields[f] for r in run]) for f in ("gyro", "accel", "mag")),
            )
        pending.clear()
        return out

    for s in sorted(samples, key=lambda s: s.timestamp):  # stable: each stream keeps its order
        if s.stream in _IMU:
            pending.setdefault(s.stream, []).append(s)
            continue
        poses += flush()
        if s.stream == "glove":
            poses += push(tracker.push_glove, s.stream, s.timestamp, s.fields["readings"])
        elif s.stream == "depth":
            poses += push(tracker.push_depth, s.stream, s.timestamp, s.fields["depth"])
    return poses + flush()


def session_metadata(sources, side: str, extra: dict | None = None) -> dict:
    """The metadata of a live session: every source's, the hand side, units, and when it started."""
    from .. import __version__

    meta = {
        "kind": "recorded session",
        "handfusion_version": __version__,
        "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "units": {"length": "mm", "angle": "rad", "time": "s", "glove": "pF", "gyro": "rad/s", "accel": "m/s^2", "mag": "uT"},
        "user": {"side": side},
        "sources": [s.name for s in sources],
    }
    for source in sources:
        for key, value in source.metadata.items():
            if key == "imus" and "imus" in meta:  # two IMU boards: one list of placements
                value = {**meta["imus"], **value, "placements": meta["imus"].get("placements", []) + value.get("placements", [])}
            meta[key] = value
    meta.update(extra or {})
    return meta


@dataclass(frozen=True)
class RunSummary:
    """What one run did: ``wall_s``; ``samples`` per stream; ``ticks`` fused; ``tick_ms`` the
    tracker's processing time per completed tick (mean, p99); ``lag_ms`` how far behind the
    session clock each pose was emitted (mean, p99; only meaningful live or paced);
    ``sources`` their final :class:`SourceStatus`; ``issues`` of tracker and sinks; the tracker's
    ``calibration`` at the end (:meth:`~handfusion.fusion.tracker.Tracker.calibration_state`);
    ``depth_skipped``: depth frames recorded but not estimated because the loop ran behind."""

    wall_s: float
    samples: dict
    ticks: int
    tick_ms: tuple[float, float]
    lag_ms: tuple[float, float]
    sources: dict
    issues: tuple[str, ...] = ()
    recording: str | None = None
    paced: bool = True
    calibration: CalibrationState | None = None
    depth_skipped: int = 0

    def format(self) -> str:
        lines = [f"{self.ticks} poses in {self.wall_s:.1f} s; samples: " + ", ".join(f"{k} {v}" for k, v in self.samples.items())]
        if self.ticks:
            line = f"tracker per pose: mean {self.tick_ms[0]:.1f} ms, p99 {self.tick_ms[1]:.1f} ms"
            if self.paced:
                line += f"; pose behind the clock: mean {self.lag_ms[0]:.0f} ms, p99 {self.lag_ms[1]:.0f} ms"
            lines.append(line)
        if self.depth_skipped:
            lines.append(f"depth frames left unestimated while the tracker ran behind: {self.depth_skipped} (all recorded)")
        for name, st in self.sources.items():
            state = "finished" if st.finished else "connected" if st.connected else "disconnected"
            lines.append(f"{name}: {state}, {st.samples} samples, {st.dropped} dropped, {st.reconnects} reconnects")
            lines += [f"  {issue}" for issue in st.issues[-5:]]
        lines += [f"issue: {i}" for i in self.issues]
        if self.recording:
            lines.append(f"recorded to {self.recording}")
        return "\n".join(lines)


@dataclass
class Pipeline:
    """Runs ``sources`` into an optional recording at ``record_path``, an optional ``tracker``
    (made from the sources' metadata by ``make_tracker(metadata, rates_hz)`` once they have
    started) and ``sinks`` (objects with ``send(pose)`` and ``close()``).  With paced sources
    (devices, a real-time replay) and ``newest_depth_only``, a loop that runs behind hands the
    tracker only the newest of the depth frames waiting (:func:`newest_depth_only`)."""

    sources: list
    make_tracker: object = None
    sinks: list = field(default_factory=list)
    record_path: str | None = None
    side: str = "right"
    metadata: dict = field(default_factory=dict)
    poll_s: float = 0.005
    newest_depth_only: bool = True

    def run(self, duration_s: float | None = None, stop=None, on_pose=None, on_second=None) -> RunSummary:
        """Until ``duration_s`` (session clock) passes, every source has finished, ``stop``
        (a ``threading.Event``) is set, or Ctrl-C.  ``on_pose(pose)`` is called for each pose,
        ``on_second(t, samples)`` once a second of the session clock with the samples per stream so far."""
        clock = SessionClock()
        started = []
        writer = tracker = None
        counts, tick_s, lags, issues = {}, [], [], []
        paced = all(getattr(s, "realtime", True) for s in self.sources)
        depth_skipped = 0
        sinks = Fanout(self.sinks)
        start = time.perf_counter()
        try:
            for source in self.sources:
                source.start(clock)
                started.append(source)
            streams = [spec for s in self.sources for spec in s.streams]
            names = [s.name for s in streams]
            dup = sorted({n for n in names if names.count(n) > 1})
            if dup:
                raise ValueError(f"two sources give the stream {dup[0]!r}")
            specs = {s.name: s for s in streams}
            meta = session_metadata(self.sources, self.side, self.metadata)
            if self.record_path:
                writer = RecordingWriter(self.record_path, meta, streams)
            if self.make_tracker is not None:
                tracker = self.make_tracker(meta, {s.name: s.rate_hz for s in streams})
            sinks.start(meta)
            next_second = 1.0
            while True:
                batch = []
                for source in self.sources:
                    samples = _fitting(source.poll(self.poll_s / max(len(self.sources), 1)), specs, issues)
                    if samples and writer is not None:
                        _write(writer, samples, issues)
                    batch += samples
                for s in batch:
                    counts[s.stream] = counts.get(s.stream, 0) + 1
                sinks.send_samples(batch)
                if batch and tracker is not None:
                    t0 = time.perf_counter()
                    to_track = batch
                    if paced and self.newest_depth_only:
                        to_track, skipped = newest_depth_only(batch)
                        depth_skipped += skipped
                    poses = feed(tracker, to_track, issues)
                    if poses:
                        tick_s += [(time.perf_counter() - t0) / len(poses)] * len(poses)
                    now = clock.now()
                    for pose in poses:
                        lags.append(now - pose.timestamp)
                        sinks.send(pose)
                        if on_pose is not None:
                            on_pose(pose)
                if on_second is not None and clock.now() >= next_second:
                    on_second(clock.now(), dict(counts))
                    next_second = math.floor(clock.now()) + 1.0
                done = all(getattr(s, "finished", False) for s in self.sources)
                if done or (stop is not None and stop.is_set()):
                    break
                if duration_s is not None and clock.now() >= duration_s:
                    break
                if not batch:
                    time.sleep(self.poll_s / 5)
            if tracker is not None:
                for pose in tracker.finish():
                    sinks.send(pose)
                    if on_pose is not None:
                        on_pose(pose)
        except KeyboardInterrupt:
            pass  # a user's stop: close everything below, keep what was recorded
        finally:
            statuses = {}
            for source in started:
                statuses[source.name] = _status(source)
                source.close()
            sinks.close()
            if writer is not None:
                writer.close()
        issues += sinks.issues
        calibration = None
        if tracker is not None:
            issues = list(tracker.issues) + issues
            calibration = tracker.calibration_state()
        return RunSummary(
            time.perf_counter() - start,
            counts,
            len(lags),
            _mean_p99(np.array(tick_s) * 1e3),
            _mean_p99(np.array(lags) * 1e3),
            statuses,
            tuple(dict.fromkeys(issues)),
            str(self.record_path) if self.record_path else None,
            paced,
            calibration,
            depth_skipped,
        )


def _fitting(samples: list[Sample], specs: dict, issues: list) -> list[Sample]:
    """The samples whose stream and field shapes are those their source announced; the others are
    left out of the recording and the tracker, with an issue (e.g. a glove swapped mid-session)."""
    kept = []
    for s in samples:
        spec = specs.get(s.stream)
        if (
            spec is not None
            and s.fields.keys() == spec.fields.keys()
            and all(np.shape(s.fields[f]) == shape for f, (_, shape) in spec.fields.items())
        ):
            kept.append(s)
            continue
        why = (
            "an unannounced stream" if spec is None else f"fields {', '.join(f'{f} {np.shape(v)}' for f, v in s.fields.items())}"
        )
        expected = "" if spec is None else f", expected {', '.join(f'{f} {shape}' for f, (_, shape) in spec.fields.items())}"
        message = f"{s.stream}: samples with {why}{expected} are not recorded or tracked"
        if message not in issues:
            issues.append(message)
    return kept


def _write(writer: RecordingWriter, samples: list[Sample], issues: list) -> None:
    """Samples into the recording, one batch per run of a stream (fewer, larger messages); a run
    the writer refuses (a sample that does not fit its stream) is left out, with an issue."""
    i, n = 0, len(samples)
    while i < n:
        j = i + 1
        while j < n and samples[j].stream == samples[i].stream:
            j += 1
        run = samples[i:j]
        try:
            fields = {f: np.stack([s.fields[f] for s in run]) for f in run[0].fields}
            writer.write(run[0].stream, np.array([s.timestamp for s in run]), **fields)
        except (ValueError, KeyError) as exc:
            issues.append(f"{run[0].stream}: {len(run)} samples not recorded ({exc})")
        i = j


def _status(source) -> SourceStatus:
    try:
        return source.status()
    except Exception as exc:  # noqa: BLE001
        return SourceStatus(connected=False, issues=(f"status unavailable ({exc})",))


def _mean_p99(values_ms: np.ndarray) -> tuple[float, float]:
    if not len(values_ms):
        return (math.nan, math.nan)
    return float(values_ms.mean()), float(np.percentile(values_ms, 99))
