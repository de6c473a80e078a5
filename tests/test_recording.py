"""Session recordings (MCAP): exact round trips, cut and damaged files, kill -9, bad input."""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer

from handfusion.io import recording as rec
from handfusion.io.recording import (
    SCHEMA_VERSION,
    Recording,
    RecordingError,
    RecordingWriter,
    StreamSpec,
    describe,
    read_recording,
)
from handfusion.io.recording import writer as rec_writer
from handfusion.io.recording.schema import _BATCH_HEADER

REPO = Path(__file__).resolve().parents[1]

SPECS = (
    StreamSpec("glove", {"readings": ("float32", (44,))}, 60.0, {"readings": "pF"}),
    StreamSpec(
        "imu/hand",
        {"gyro": ("float32", (3,)), "accel": ("float32", (3,)), "mag": ("float32", (3,))},
        100.0,
        {"gyro": "rad/s", "accel": "m/s^2", "mag": "uT"},
    ),
    StreamSpec("depth", {"depth": ("uint16", (24, 32))}, 30.0, {"depth": "depth_unit"}),
    StreamSpec(
        "truth/glove", {"dofs": ("float64", (28,)), "joints": ("float64", (21, 3))}, 60.0, {"dofs": "rad", "joints": "mm"}
    ),
    StreamSpec("truth/depth", {"visibility": ("bool", (21,)), "frame": ("int64", ())}, 30.0),
)
METADATA = {
    "user": "u07",
    "scenario": "pinch",
    "seed": 1234,
    "units": {"length": "mm", "time": "s"},
    "camera": {"width": 32, "height": 24, "fx": 47.5, "fy": 47.5, "cx": 16.0, "cy": 12.0, "depth_unit_mm": 0.125},
    "glove": {"sensors": [f"s{i}" for i in range(44)]},
    "imu_placement": ["hand", "forearm", "upper_arm"],
}


def _session(duration_s: float, seed: int = 0) -> dict:
    """Per stream: ``(timestamps, {field: array})`` with NaN, -0.0 and extreme values mixed in."""
    rng = np.random.default_rng(seed)
    out = {}
    for spec in SPECS:
        n = int(round(duration_s * spec.rate_hz))
        ts = np.arange(n) / spec.rate_hz + 0.001 * rng.random()
        fields = {}
        for name, (dtype, shape) in spec.fields.items():
            dt = np.dtype(dtype)
            if dt.kind == "f":
                a = rng.normal(0, 100, (n, *shape)).astype(dt)
                a.flat[::97] = np.nan
                a.flat[1::89] = -0.0
            elif dt.kind == "b":
                a = rng.random((n, *shape)) < 0.5
            else:
                info = np.iinfo(dt)
                a = rng.integers(info.min, info.max, (n, *shape), dtype=dt, endpoint=True)
            fields[name] = a
        out[spec.name] = (ts, fields)
    return out


def _write_interleaved(path, session, flush_interval_s=0.5, compression="lz4", rng=None):
    """Write every stream in batches of 1 to 7 samples, interleaved by time."""
    rng = rng or np.random.default_rng(1)
    with RecordingWriter(path, METADATA, SPECS, flush_interval_s, compression=compression) as w:
        cursors = {name: 0 for name in session}
        while any(cursors[n] < len(session[n][0]) for n in session):
            live = [n for n in session if cursors[n] < len(session[n][0])]
            name = min(live, key=lambda n: session[n][0][cursors[n]])
            ts, fields = session[name]
            i = cursors[name]
            j = min(len(ts), i + int(rng.integers(1, 8)))
            if j == i + 1 and rng.random() < 0.5:  # one bare sample, scalar timestamp
                w.write(name, float(ts[i]), **{f: a[i] for f, a in fields.items()})
            else:
                w.write(name, ts[i:j], **{f: a[i:j] for f, a in fields.items()})
            cursors[name] = j


def _assert_bitwise(a: np.ndarray, b: np.ndarray):
    assert a.dtype == b.dtype and a.shape == b.shape
    assert a.tobytes() == b.tobytes()


def _assert_prefix(recording: Recording, session: dict) -> int:
    """Every stream is the first n samples of the original; returns the samples kept."""
    kept = 0
    for name, (ts, fields) in session.items():
        stream = recording.streams[name]
        n = len(stream)
        assert n <= len(ts)
        _assert_bitwise(stream.timestamps, ts[:n])
        for f, a in fields.items():
            _assert_bitwise(stream[f], a[:n])
        kept += n
    return kept


@pytest.mark.parametrize("compression", ["lz4", "zstd", "none"])
def test_round_trip_is_exact(tmp_path, compression):
    session = _session(2.0)
    path = tmp_path / "s.mcap"
    _write_interleaved(path, session, compression=compression)
    r = read_recording(path)
    assert r.complete and r.schema_version == SCHEMA_VERSION
    assert r.metadata == METADATA
    assert list(r.streams) == [s.name for s in SPECS]
    for spec in SPECS:
        assert r.streams[spec.name].spec == spec
        assert hash(r.streams[spec.name].spec) == hash(spec)
    assert _assert_prefix(r, session) == sum(len(ts) for ts, _ in session.values())
    glove = r["glove"]
    assert glove.rate_hz == pytest.approx(60.0) and glove.duration_s == pytest.approx(119 / 60)
    assert not glove["readings"].flags.writeable
    with pytest.raises(KeyError, match="glove.*nope"):
        glove["nope"]


def test_a_stream_left_on_disk_reads_back_the_same_samples_a_chunk_at_a_time(tmp_path):
    session = _session(6.0)
    path = tmp_path / "s.mcap"
    _write_interleaved(path, session, flush_interval_s=0.2, compression="zstd")  # many chunks
    whole, lazy = read_recording(path), read_recording(path, on_disk=("depth",))
    frames, expected = lazy["depth"]["depth"], session["depth"][1]["depth"]
    assert isinstance(frames, rec.FrameField) and len(frames._parts) > 5  # spread over chunks
    assert (frames.shape, frames.dtype, len(frames), frames.ndim) == (expected.shape, expected.dtype, len(expected), 3)
    assert frames.nbytes == expected.nbytes
    for i in (0, 1, len(expected) // 2, len(expected) - 1, -1):
        _assert_bitwise(frames[i], expected[i])
        assert not frames[i].flags.writeable
    _assert_bitwise(np.asarray(frames), expected)
    _assert_bitwise(frames[5:40:3], expected[5:40:3])
    mask = np.arange(len(expected)) % 7 == 0
    _assert_bitwise(frames[mask], expected[mask])
    _assert_bitwise(frames[[3, 1, 2]], expected[[3, 1, 2]])
    with pytest.raises(IndexError, match="out of range"):
        frames[len(expected)]
    # The other streams and the timestamps are loaded as ever.
    _assert_bitwise(lazy["depth"].timestamps, whole["depth"].timestamps)
    _assert_bitwise(lazy["glove"]["readings"], whole["glove"]["readings"])
    # In order, each chunk is read once and only one is held.
    reads, frames._cached = [], None
    for i in range(len(frames)):
        before = frames._cached
        frames[i]
        if frames._cached is not before:
            reads.append(frames._cached[0])
    assert reads == sorted(set(reads)) == sorted({offset for offset, _, _ in frames._parts})


def test_a_damaged_file_asked_for_a_stream_on_disk_loads_its_prefix_whole(tmp_path):
    data, session, _ = _small_file()
    with open(_write_small_copy(tmp_path, data), "rb") as f:
        middle = make_reader(f).get_summary().chunk_indexes[1]
    damaged = bytearray(data)
    damaged[middle.chunk_start_offset + middle.chunk_length - 20] ^= 0xFF
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(damaged))
    r = read_recording(path, on_disk=("depth",))
    assert not r.complete and isinstance(r["depth"]["depth"], np.ndarray)
    _assert_prefix(r, session)


def test_one_big_batch_is_split_into_chunks_that_survive_a_cut(tmp_path):
    spec = StreamSpec("depth", {"depth": ("uint16", (240, 320))}, 30.0)
    frames = np.random.default_rng(2).integers(0, 4000, (90, 240, 320), dtype=np.uint16)
    path = tmp_path / "d.mcap"
    with RecordingWriter(path, {}, [spec], compression="none") as w:
        w.write("depth", np.arange(90) / 30, depth=frames)  # 3 s, 13.8 MB in one call
    data = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    cut = read_recording(tmp_path / "cut.mcap")
    n = len(cut["depth"])
    assert not cut.complete and 30 <= n < 60  # a prefix, in pieces of at most 0.5 s
    _assert_bitwise(cut["depth"]["depth"], frames[:n])
    assert len(read_recording(path)["depth"]) == 90


@functools.cache
def _small_file() -> tuple[bytes, dict, int]:
    """A 4 s recording with 0.25 s flushes: its bytes, the data, and where its Metadata record ends."""
    session = _session(4.0, seed=5)
    path = Path(tempfile.mkdtemp()) / "small.mcap"
    _write_interleaved(path, session, flush_interval_s=0.25)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    (index,) = summary.metadata_indexes
    return path.read_bytes(), session, index.offset + index.length


def _write_small_copy(tmp_path, data):
    path = tmp_path / "copy.mcap"
    path.write_bytes(data)
    return path


def _open_bytes(data: bytes) -> Recording:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "cut.mcap"
        path.write_bytes(data)
        try:
            return read_recording(path)
        except RecordingError as exc:
            assert str(path) in str(exc) and "\n" not in str(exc)
            raise


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(fraction=st.floats(0.0, 1.0))
@example(fraction=0.0)
@example(fraction=1.0)
def test_a_file_cut_anywhere_opens_as_a_prefix(fraction):
    data, session, metadata_end = _small_file()
    cut = int(fraction * len(data))
    if cut < metadata_end:  # cut inside the header or the Metadata record: nothing to go on
        with pytest.raises(RecordingError, match="not a handfusion recording"):
            _open_bytes(data[:cut])
        return
    r = _open_bytes(data[:cut])
    assert r.metadata == METADATA and [s.spec for s in r.streams.values()] == list(SPECS)
    assert r.complete == (cut == len(data))
    kept = _assert_prefix(r, session)
    if cut >= len(data) - 8:  # only the summary (or less) lost: every sample is still there
        assert kept == sum(len(ts) for ts, _ in session.values())


def test_cut_just_after_the_metadata_record_is_valid_and_empty():
    data, _, metadata_end = _small_file()
    r = _open_bytes(data[:metadata_end])
    assert not r.complete and r.metadata == METADATA and r.n_samples == 0
    assert r["depth"]["depth"].shape == (0, 24, 32) and r["truth/depth"]["visibility"].dtype == bool
    with pytest.raises(RecordingError):
        _open_bytes(data[: metadata_end - 1])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_damaged_bytes_give_a_prefix_or_a_recording_error(data):
    original, session, _ = _small_file()
    damaged = bytearray(original)
    for _ in range(data.draw(st.integers(1, 4))):
        pos = data.draw(st.integers(0, len(damaged) - 1))
        damaged[pos] = data.draw(st.integers(0, 255))
    try:
        r = _open_bytes(bytes(damaged))
    except RecordingError:
        return
    assert r.metadata == METADATA
    _assert_prefix(r, session)


def test_a_damaged_chunk_in_the_middle_ends_the_prefix_there(tmp_path):
    data, session, _ = _small_file()
    with open(_write_small_copy(tmp_path, data), "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    middle = chunks[len(chunks) // 2]
    damaged = bytearray(data)
    damaged[middle.chunk_start_offset + middle.chunk_length - 20] ^= 0xFF  # inside the chunk's data
    r = _open_bytes(bytes(damaged))
    assert not r.complete
    kept = _assert_prefix(r, session)
    assert 0 < kept < sum(len(ts) for ts, _ in session.values())
    assert max(s.timestamps[-1] for s in r.streams.values()) < middle.message_end_time / 1e9 + 1e-6


def test_a_chunk_emptied_without_a_checksum_ends_the_prefix_there(tmp_path):
    # Zeroing a chunk's sizes and CRC field leaves a valid empty chunk that no checksum flags (CRC 0
    # means "none" in MCAP) and a summary that still checks out: only the streams' message numbers
    # show that messages are missing.
    data, session, _ = _small_file()
    with open(_write_small_copy(tmp_path, data), "rb") as f:
        reader = make_reader(f)
        chunks = sorted(reader.get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
        middle = chunks[len(chunks) // 2]
        # Messages are written in time order, so the chunks before this one hold the messages logged before it.
        before = {name: 0 for name in session}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            if channel.topic in before and message.log_time < middle.message_start_time:
                before[channel.topic] += _BATCH_HEADER.unpack_from(message.data)[0]
    damaged = bytearray(data)
    at = middle.chunk_start_offset + 1 + 8 + 8 + 8  # opcode, length, start and end times: the uncompressed size
    n = 8 + 4 + 4 + len(middle.compression) + 8  # uncompressed size, CRC, compression name, records' length
    damaged[at : at + n] = bytes(n)
    r = _open_bytes(bytes(damaged))
    assert not r.complete
    _assert_prefix(r, session)
    assert {name: len(r.streams[name]) for name in session} == before
    assert 0 < sum(before.values()) < sum(len(ts) for ts, _ in session.values())


_CHILD = r"""
import sys
import numpy as np
from handfusion.io.recording import RecordingWriter, StreamSpec
specs = [StreamSpec("glove", {"readings": ("float32", (44,))}, 60.0),
         StreamSpec("imu/hand", {"gyro": ("float32", (3,))}, 100.0),
         StreamSpec("depth", {"depth": ("uint16", (60, 80))}, 30.0)]
t = 0.0
# The writer's clock is the samples' own: a wall-clock flush falls due every 0.5 s of them.
with RecordingWriter(sys.argv[1], {"scenario": "kill"}, specs, flush_interval_s=0.5, clock=lambda: t) as w:
    for k in range(int(sys.argv[2]) + 1):  # 300 Hz ticks: glove every 5th, IMU every 3rd, depth every 10th
        t = k / 300
        if k % 5 == 0:
            w.write("glove", t, readings=np.full(44, t, np.float32))
        if k % 3 == 0:
            w.write("imu/hand", t, gyro=np.full(3, t, np.float32))
        if k % 10 == 0:
            w.write("depth", t, depth=np.full((60, 80), k, np.uint16))
    print(repr(t), flush=True)
    sys.stdin.read()  # mid-recording, the last chunk open, until killed
"""


def test_kill_9_mid_recording_keeps_all_but_the_last_second(tmp_path):
    path = tmp_path / "killed.mcap"
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    child = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(path), "490"],  # up to 1.633 s
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=env,
        cwd=REPO,
    )
    try:
        line = child.stdout.readline()  # the child has written everything up to its last tick
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait(60)
        child.stdin.close()
        child.stdout.close()
    assert child.returncode == -signal.SIGKILL
    last = float(line)
    assert last == 490 / 300
    r = read_recording(path)
    assert not r.complete and r.metadata == {"scenario": "kill"}
    for name, stream in r.streams.items():
        assert len(stream) > 0 and stream.timestamps[-1] >= last - 1.0, name
        assert stream.timestamps[-1] < last  # the last chunk was still open
    glove, imu, depth = r["glove"], r["imu/hand"], r["depth"]
    np.testing.assert_array_equal(glove.timestamps, np.arange(len(glove)) * 5 / 300)
    np.testing.assert_array_equal(glove["readings"], np.repeat(glove.timestamps.astype(np.float32)[:, None], 44, 1))
    np.testing.assert_array_equal(imu["gyro"][:, 0], (np.arange(len(imu)) * 3 / 300).astype(np.float32))
    np.testing.assert_array_equal(depth["depth"][:, 0, 0], np.arange(len(depth)) * 10)
    assert "complete: no (cut short — " in describe(r)


def test_flushes_by_timestamp_span_and_by_wall_clock(tmp_path):
    spec = StreamSpec("glove", {"readings": ("float32", (2,))}, 60.0)
    path = tmp_path / "open.mcap"
    now = [100.0]  # s, the writer's clock
    w = RecordingWriter(path, {}, [spec], flush_interval_s=0.25, clock=lambda: now[0])
    try:
        ts = np.arange(60) / 60  # 1 s of samples, written at once: chunks of at most 0.25 s
        w.write("glove", ts, readings=np.zeros((60, 2)))
        seen = read_recording(path)["glove"]
        assert not read_recording(path).complete and 60 - 16 <= len(seen) < 60
        now[0] += 0.2
        w.write("glove", 1.0, readings=np.ones(2))  # 0.2 s of the clock since the last flush: still open
        assert len(read_recording(path)["glove"]) == len(seen)
        now[0] += 0.05
        w.write("glove", 1.0, readings=np.ones(2))  # 0.25 s: flushed
        assert len(read_recording(path)["glove"]) == 62
    finally:
        w.close()
    assert read_recording(path).complete


@pytest.mark.parametrize(
    "content, why",
    [
        (b"", "empty file"),
        (b"hello, this is a text file\n" * 10, "wrong magic"),
        (np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes(), "wrong magic"),
        (
            b"\x89MCAP0\r\n" + np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8).tobytes(),
            "not a handfusion recording",
        ),
        (b"\x89MCAP0", "wrong magic"),
    ],
    ids=["empty", "text", "random", "magic-then-random", "half-magic"],
)
def test_garbage_is_a_recording_error_naming_the_file(tmp_path, content, why):
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(RecordingError, match=why) as info:
        read_recording(path)
    assert str(path) in str(info.value) and "not a handfusion recording" in str(info.value)


def test_truncated_to_10_bytes_and_missing_files(tmp_path):
    data, _, _ = _small_file()
    path = tmp_path / "ten.mcap"
    path.write_bytes(data[:10])
    with pytest.raises(RecordingError, match=f"{path}: not a handfusion recording .*cut short"):
        read_recording(path)
    with pytest.raises(RecordingError, match="no such file"):
        read_recording(tmp_path / "absent.mcap")
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(tmp_path)


def test_an_mcap_without_handfusion_metadata_is_refused(tmp_path):
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        channel = w.register_channel("/camera", "json", 0)
        w.add_message(channel, 1, b"{}", 1)
        w.finish()
    with pytest.raises(RecordingError, match=f"{path}: not a handfusion recording .*without handfusion session metadata"):
        read_recording(path)


def test_a_newer_schema_version_is_refused_naming_both(tmp_path, monkeypatch):
    path = tmp_path / "future.mcap"
    monkeypatch.setattr(rec_writer, "SCHEMA_VERSION", SCHEMA_VERSION + 1)  # the version it writes
    with RecordingWriter(path, {}, SPECS[:1]) as w:
        w.write("glove", [0.0], readings=np.zeros((1, 44)))
    monkeypatch.undo()
    with pytest.raises(RecordingError, match=f"{path}: schema version {SCHEMA_VERSION + 1} is newer.*up to {SCHEMA_VERSION}"):
        read_recording(path)


def test_bad_writes_name_stream_and_field(tmp_path):
    with RecordingWriter(tmp_path / "w.mcap", {}, SPECS) as w:
        with pytest.raises(ValueError, match="unknown stream 'imu/foot'"):
            w.write("imu/foot", [0.0], gyro=np.zeros((1, 3)))
        with pytest.raises(ValueError, match=r"stream 'glove', field 'readings': expected shape \(2, 44\), got \(2, 43\)"):
            w.write("glove", [0.0, 0.1], readings=np.zeros((2, 43)))
        with pytest.raises(ValueError, match=r"stream 'imu/hand', field 'mag': missing"):
            w.write("imu/hand", [0.0], gyro=np.zeros((1, 3)), accel=np.zeros((1, 3)))
        with pytest.raises(ValueError, match=r"stream 'glove', field 'extra': not a field"):
            w.write("glove", [0.0], readings=np.zeros((1, 44)), extra=1)
        with pytest.raises(ValueError, match=r"stream 'depth', field 'depth': cannot cast float64 to uint16"):
            w.write("depth", [0.0], depth=np.zeros((1, 24, 32)))
        with pytest.raises(ValueError, match=r"stream 'depth', field 'depth': values do not fit uint16"):
            w.write("depth", [0.0], depth=np.full((1, 24, 32), -1))
        w.write("depth", [0.0], depth=np.full((1, 24, 32), 65535))  # int64 that fits: fine
        with pytest.raises(ValueError, match=r"stream 'depth', timestamps: must not decrease"):
            w.write("depth", [-1.0], depth=np.zeros((1, 24, 32), np.uint16))
        with pytest.raises(ValueError, match=r"stream 'glove', timestamps: not all finite"):
            w.write("glove", [np.nan], readings=np.zeros((1, 44)))
    with pytest.raises(ValueError, match="closed"):
        w.write("glove", [1.0], readings=np.zeros((1, 44)))
    r = read_recording(tmp_path / "w.mcap")
    assert r.complete and len(r["depth"]) == 1 and r["depth"]["depth"].max() == 65535 and len(r["glove"]) == 0


def test_bad_specs_and_metadata(tmp_path):
    with pytest.raises(ValueError, match="field 'x'.*not bool, integer or float"):
        StreamSpec("s", {"x": ("U4", (1,))}, 10.0)
    with pytest.raises(ValueError, match="field 'y': has a unit but is not a field"):
        StreamSpec("s", {"x": ("float32", (1,))}, 10.0, {"y": "mm"})
    with pytest.raises(ValueError, match="rate_hz"):
        StreamSpec("s", {"x": ("float32", (1,))}, 0.0)
    with pytest.raises(ValueError, match="session/"):
        StreamSpec("session/metadata", {"x": ("float32", (1,))}, 1.0)
    assert StreamSpec("s", {"x": ("<f4", [2])}, 10).fields["x"] == ("float32", (2,))
    with pytest.raises(ValueError, match="not JSON-serialisable"):
        RecordingWriter(tmp_path / "m.mcap", {"seed": np.int64(3)}, SPECS)
    with pytest.raises(ValueError, match="unique"):
        RecordingWriter(tmp_path / "m.mcap", {}, [SPECS[0], SPECS[0]])


def test_describe(tmp_path):
    data, session, _ = _small_file()
    path = _write_small_copy(tmp_path, data)
    text = describe(read_recording(path))
    assert text.splitlines()[-1] == "complete: yes"
    assert "imu/hand" in text and " 400 samples" in text and "100.00 Hz" in text and "rad/s" in text
    assert "depth  uint16   (24, 32)" in text and "  seed: 1234" in text
    assert all(len(line) < 120 for line in text.splitlines())  # long metadata values abbreviated
    path.write_bytes(data[: len(data) // 2])
    r = read_recording(path)
    assert describe(r).splitlines()[-1] == f"complete: no (cut short — {r.n_samples} samples kept)"
