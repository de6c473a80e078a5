"""Live sources against the emulators the tests start: a pty serial glove and IMU board, an OSC
sender on loopback and a stand-in RealSense pipeline, including disconnects mid-stream."""

from __future__ import annotations

import argparse
import re
import socket
import sys
import threading
import time
import weakref

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pythonosc.osc_message_builder import build_msg

from handfusion.devices.emulators import FakeRealSense, OscGloveSender, SerialDeviceEmulator, free_udp_port
from handfusion.devices.osc import OscGloveSource
from handfusion.devices.protocol import Header, checksum, format_glove
from handfusion.devices.reader import DeviceClock
from handfusion.devices.realsense import RealSenseSource
from handfusion.devices.samples import SessionClock, SourceError, SourceStatus
from handfusion.devices.serial import SerialGloveSource, SerialImuSource
from handfusion.devices.specs import SpecError, open_sources, parse_source_spec, source_spec
from handfusion.io.recording import RecordingWriter, StreamSpec, read_recording
from handfusion.wearable import DEFAULT_PLACEMENTS

FAST = {"retry_s": (0.02, 0.1)}  # reconnect attempts for tests
#: Emulators start playing this long after the session clock, once the source is open (s).
LEAD_S = 0.15


#: When each collected sample was handed on (time.monotonic(), the session clock's).
_POLLED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
#: The field whose first value names a test sample's row (IMU: gyro x).
_ROW_FIELD = {"glove": "readings", "depth": "depth"}


def _row(sample) -> int:
    return int(sample.fields[_ROW_FIELD.get(sample.stream, "gyro")].flat[0])


def _collect(source, until, timeout_s: float = 30.0) -> list:
    """Poll ``source`` until ``until(samples so far)`` holds: the samples in arrival order.  The
    devices play in real time; the timeout only guards against a hang."""
    out, end = [], time.monotonic() + timeout_s
    while not until(out):
        assert time.monotonic() < end, f"{source.name}: still waiting after {timeout_s} s ({len(out)} samples, {source.status()})"
        got = source.poll(0.02)
        now = time.monotonic()
        for s in got:
            _POLLED[s] = now
        out += got
    return out


def _at_least(n: int):
    """Until ``n`` samples have arrived."""
    return lambda out: len(out) >= n


def _through(last: int, streams: int = 1):
    """Until the sample of row ``last`` of each of ``streams`` streams has arrived: the devices send in
    order, so everything sent before it has been read."""
    return lambda out: sum(_row(s) == last for s in out) >= streams


def _status(source, holds):
    """Until the source's status satisfies ``holds``."""
    return lambda out: holds(source.status())


def _indexed_readings(n: int, channels: int, seed: int = 0) -> np.ndarray:
    """Readings whose first channel is the sample's index, so a received sample names its row."""
    r = np.random.default_rng(seed).normal(100.0, 15.0, (n, channels)).astype(np.float32)
    r[:, 0] = np.arange(n)
    return r


def _check_times(out, rows, sent_s, clock, device_spacing: bool = True) -> None:
    """Timestamps increase; none is before its sample was due to be sent (``sent_s``, session
    clock) or after it was handed on (but for the device clock's 1 ms tolerance on its anchor);
    with a device clock, consecutive samples keep its spacing (all but where the offset was
    lowered to a quicker sample, or the device came back)."""
    t = np.array([s.timestamp for s in out])
    polled = np.array([_POLLED[s] for s in out]) - clock.start
    assert (np.diff(t) > 0).all()
    assert (t >= sent_s[rows] - 1e-3).all() and (t <= polled + DeviceClock().min_correction_s + 1e-6).all()
    if device_spacing:
        same = np.isclose(np.diff(t), np.diff(sent_s[rows]), rtol=0, atol=1e-5)
        assert same.mean() > 0.8


def _check_against_sent(out, times, readings, clock, device_spacing: bool = True) -> np.ndarray:
    """Every sample equals the row it names (float32 exactly, NaN where missing), at the times of
    :func:`_check_times`.  Returns the rows received."""
    rows = np.array([int(s.fields["readings"][0]) for s in out])
    np.testing.assert_array_equal(np.stack([s.fields["readings"] for s in out]), readings[rows])
    _check_times(out, rows, times, clock, device_spacing)
    return rows


def _play(emulator, make_source, until):
    """Start ``emulator`` ``LEAD_S`` after a new session clock and read it with
    ``make_source(emulator)`` until ``until`` (:func:`_collect`): ``(samples, status, source, clock)``."""
    clock = SessionClock()
    with emulator:
        emulator.start(at=clock.start + LEAD_S)
        with make_source(emulator) as source:
            source.start(clock)
            out = _collect(source, until)
            status = source.status()
    return out, status, source, clock


def _outage(source, cut, restore):
    """``cut()`` the device, read until the source reports it lost, ``restore()`` it: (the samples
    read, the status in the gap)."""
    cut()
    out = _collect(source, _status(source, lambda st: not st.connected))
    during = source.status()
    restore()
    return out, during


def _play_through_outage(emulator, make_source, last: int, streams: int = 1):
    """Like :func:`_play` through row ``last``, with the serial device disconnected once 50 samples
    have arrived until the source notices: ``(samples, status in the gap, final status, session time
    the source had the port again, clock)``."""
    clock = SessionClock()
    with emulator:
        emulator.start(at=clock.start + LEAD_S)
        with make_source(emulator) as source:
            source.start(clock)
            out = _collect(source, _at_least(50))
            gap, during = _outage(source, emulator.disconnect, emulator.reconnect)
            out += gap
            out += _collect(source, _status(source, lambda st: st.reconnects == 1))
            reconnected_at = clock.now()
            out += _collect(source, _through(last, streams))
            status = source.status()
    assert not during.connected
    assert status.connected and status.reconnects == 1
    assert any("device lost" in i for i in status.issues) and any("reconnected" in i for i in status.issues)
    return out, during, status, reconnected_at, clock


# --------------------------------------------------------------------------- serial glove


def test_serial_glove_delivers_what_the_device_sent():
    n, channels = 200, 8
    times = np.arange(n) / 250.0
    readings = _indexed_readings(n, channels)
    readings[7, 3] = readings[50, 1:4] = np.nan  # missing sensors
    emulator = SerialDeviceEmulator.glove(times, readings, device_clock_offset_s=1000.0, device="G-7")
    out, status, source, clock = _play(emulator, lambda e: SerialGloveSource(e.path, header_timeout_s=1.0), _through(n - 1))
    assert source.metadata["glove"] == {"channels": channels, "rate_hz": 250.0, "device": "G-7", "port": emulator.path}
    (spec,) = source.streams
    assert spec.name == "glove" and dict(spec.fields) == {"readings": ("float32", (channels,))} and spec.units["readings"] == "pF"
    rows = _check_against_sent(out, times + LEAD_S, readings, clock)
    np.testing.assert_array_equal(rows, np.arange(n))
    assert status.connected and status.samples == n and status.dropped == 0 and status.reconnects == 0


def test_serial_glove_reconnects_mid_stream():
    n = 300
    times = np.arange(n) / 250.0
    readings = _indexed_readings(n, 4)
    emu = SerialDeviceEmulator.glove(times, readings, device_clock_offset_s=-50.0)
    out, _, _, reconnected_at, clock = _play_through_outage(emu, lambda e: SerialGloveSource(e.path, **FAST), n - 1)
    rows = _check_against_sent(out, times + LEAD_S, readings, clock)
    assert rows.min() < 0.3 * 250 and rows.max() == n - 1
    # Everything due after the source had the port again arrived.
    after = np.array(emu.sent)[times[emu.sent] + LEAD_S > reconnected_at]
    assert len(after) > 50 and np.isin(after, rows).all()


def test_garbage_bad_checksums_and_missing_values_are_dropped_and_counted():
    n = 120
    times = np.arange(n) / 300.0
    readings = _indexed_readings(n, 5)
    readings[30:40, 2] = np.nan
    lines = [format_glove(t, r) for t, r in zip(times, readings)]
    bad = {
        10: b"\x00\xff\xfe line noise\n",
        20: lines[20][:-3] + b"\n",  # the checksum cut short
        25: lines[25][:8] + b"9" + lines[25][9:],  # a digit changed: the checksum fails
        60: b"$HFG,1.0,1,2,x,4,5*%02X\n" % checksum(b"HFG,1.0,1,2,x,4,5"),  # framed, but not a number
        61: b"$HFG,1.0,1,2,3,4,5\n",
        90: b"$" + b"7" * 5000 + b"\n",  # overlong
    }
    script = [bad.get(i, line) for i, line in enumerate(lines)]
    out, status, _, clock = _play(
        SerialDeviceEmulator(Header.glove(5, 300.0), times, script), lambda e: SerialGloveSource(e.path), _through(n - 1)
    )
    rows = _check_against_sent(out, times + LEAD_S, readings, clock)
    np.testing.assert_array_equal(rows, sorted(set(range(n)) - set(bad)))
    assert status.dropped == len(bad) and status.connected and status.reconnects == 0
    numbered = [(int(m.group(1)), i) for i in status.issues if (m := re.search(r"line (\d+): field", i))]
    assert len(numbered) == len(bad)
    # The issues name each bad line by its number on the port (one header line before the samples).
    assert [k for k, _ in numbered] == [k + 2 for k in sorted(bad)]
    assert "field checksum" in numbered[1][1] and "field readings[2]" in numbered[3][1]


def test_a_glove_with_another_channel_count_is_reported():
    """A glove swapped mid-stream for one with 6 channels, then the 4-channel glove back."""
    t = np.arange(90) / 300.0
    first, other = _indexed_readings(90, 4), _indexed_readings(90, 6, seed=1)
    script = (
        [format_glove(t[i], first[i]) for i in range(30)]
        + [Header.glove(6, 300.0, "other").to_line()]
        + [format_glove(t[i], other[i]) for i in range(31, 60)]
        + [Header.glove(4, 300.0, "first").to_line()]
        + [format_glove(t[i], first[i]) for i in range(61, 90)]
    )
    emulator = SerialDeviceEmulator(Header.glove(4, 300.0, "first"), t, script)
    out, status, source, clock = _play(emulator, lambda e: SerialGloveSource(e.path), _through(89))
    rows = _check_against_sent(out, t + LEAD_S, first, clock)
    np.testing.assert_array_equal(rows, [*range(30), *range(61, 90)])
    assert status.dropped == 29 and source.streams[0].fields["readings"][1] == (4,)
    assert any("now has 6 channels, the session 4" in i for i in status.issues)
    assert any("again a 4-channel glove" in i for i in status.issues)


def test_a_glove_without_header_is_taken_from_its_samples():
    times = np.arange(200) / 100.0
    readings = _indexed_readings(200, 3)
    clock = SessionClock()
    with SerialDeviceEmulator(None, times, [format_glove(t, r) for t, r in zip(times, readings)]) as emu:
        emu.start(at=clock.start)
        with SerialGloveSource(emu.path, header_timeout_s=0.3) as source:
            source.start(clock)
            out = _collect(source, _at_least(10))
    assert source.header.channels == 3 and source.header.rate_hz == pytest.approx(100.0)
    assert any("sent no header" in i for i in source.status().issues)
    _check_against_sent(out, times, readings, clock)


def test_serial_errors_at_start_are_source_errors(tmp_path):
    with pytest.raises(SourceError, match="nothing-here"):
        SerialGloveSource(str(tmp_path / "nothing-here")).start(SessionClock())
    silent = SerialDeviceEmulator(None, [], [])
    with silent.start(), pytest.raises(SourceError, match="no handfusion glove header"):
        SerialGloveSource(silent.path, header_timeout_s=0.2).start(SessionClock())
    board = SerialDeviceEmulator(Header.imu(["hand"], 100.0), [], [])
    with board.start(), pytest.raises(SourceError, match="announces itself as imu, not glove"):
        SerialGloveSource(board.path).start(SessionClock())


# --------------------------------------------------------------------------- serial IMU board


def test_serial_imu_board_streams_each_segment():
    from handfusion.sensors.imu.calibration import nominal_mountings

    rng = np.random.default_rng(3)
    data = {}
    for k, segment in enumerate(("hand", "forearm", "upper_arm")):
        t = np.arange(120) / 200.0 + 0.001 * k
        values = rng.normal(0.0, 5.0, (3, 120, 3)).astype(np.float32)
        values[0, :, 0] = np.arange(120)  # the row, in gyro x
        values[2, 5] = np.nan  # no magnetometer reading
        data[segment] = (t, *values)
    emulator = SerialDeviceEmulator.imu(data, 200.0, device_clock_offset_s=77.0)
    out, status, source, clock = _play(emulator, lambda e: SerialImuSource(e.path), _through(119, streams=3))
    assert [s.name for s in source.streams] == ["imu/hand", "imu/forearm", "imu/upper_arm"]
    assert source.metadata["imus"]["placements"] == [p.to_dict() for p in DEFAULT_PLACEMENTS]
    assert set(nominal_mountings(source.metadata)) == {"hand", "forearm", "upper_arm"}
    assert status.dropped == 0 and status.samples == 360
    for segment, (t, gyro, accel, mag) in data.items():
        mine = [s for s in out if s.stream == f"imu/{segment}"]
        rows = np.array([int(s.fields["gyro"][0]) for s in mine])
        np.testing.assert_array_equal(rows, np.arange(120))
        for name, sent in (("gyro", gyro), ("accel", accel), ("mag", mag)):
            np.testing.assert_array_equal(np.stack([s.fields[name] for s in mine]), sent)
        _check_times(mine, rows, t + LEAD_S, clock)


@pytest.mark.slow  # the serial glove's reconnect test is the fast one
def test_serial_imu_board_reconnects_mid_stream():
    n = 400
    data = {}
    for k, segment in enumerate(("hand", "forearm", "upper_arm")):
        values = np.random.default_rng(k).normal(0.0, 5.0, (3, n, 3)).astype(np.float32)
        values[0, :, 0] = np.arange(n)  # the row, in gyro x
        data[segment] = (np.arange(n) / 200.0, *values)
    emu = SerialDeviceEmulator.imu(data, 200.0, device_clock_offset_s=-20.0)
    out, *_ = _play_through_outage(emu, lambda e: SerialImuSource(e.path, **FAST), n - 1, streams=3)
    for segment in data:
        rows = np.array([int(s.fields["gyro"][0]) for s in out if s.stream == f"imu/{segment}"])
        # Rows before the cut and after the port came back, in order, each once, up to the last one sent.
        assert rows.min() < 0.3 * 200 and rows.max() == n - 1 and np.all(np.diff(rows) > 0)
        assert len(rows) > 0.5 * n


# --------------------------------------------------------------------------- OSC glove


@pytest.mark.parametrize("bundle", [True, False])
def test_osc_glove_delivers_what_the_glove_sent(bundle):
    n = 150
    times = np.arange(n) / 250.0
    readings = _indexed_readings(n, 6)
    readings[9, 4] = np.nan
    port = free_udp_port()
    sender = OscGloveSender(port, times, readings, bundle=bundle)
    out, _, source, clock = _play(sender, lambda e: OscGloveSource(port, "127.0.0.1", rate_hz=250.0), _through(n - 1))
    assert source.metadata["glove"]["channels"] == 6
    rows = _check_against_sent(out, times + LEAD_S, readings, clock, device_spacing=bundle)
    assert len(rows) >= n - 2  # loopback UDP: the source binds as the first message goes out


def test_osc_glove_silence_garbage_and_another_count():
    n = 300
    times = np.arange(n) / 250.0
    readings = _indexed_readings(n, 4)
    port = free_udp_port()
    clock = SessionClock()
    with OscGloveSender(port, times, readings) as sender:
        sender.start(at=clock.start)
        with OscGloveSource(port, "127.0.0.1", stale_after_s=0.15, **FAST) as source:
            source.start(clock)
            out = _collect(source, _at_least(20))
            gap, during = _outage(source, sender.disconnect, sender.reconnect)
            sender.send_raw(b"not osc at all")
            sender.send_raw(build_msg("/glove/readings", [1.0] * 7).dgram)  # another glove's count
            out += gap + _collect(source, _status(source, lambda st: st.reconnects == 1))
            resumed = source.status()
            out += _collect(source, _through(n - 1))
            status = source.status()
    assert not during.connected and any("no OSC message" in i for i in during.issues)
    assert resumed.connected and resumed.reconnects == 1
    assert status.reconnects == 1 and status.dropped == 2
    assert any("7 values, the glove had 4" in i for i in status.issues)
    rows = _check_against_sent(out, times, readings, clock)
    assert rows.max() == n - 1


@settings(max_examples=5, deadline=None)
@given(
    datagrams=st.lists(st.binary(max_size=200), min_size=40, max_size=40),
    cuts=st.lists(st.integers(0, 400), min_size=40, max_size=40),
)
def test_fuzz_osc_datagrams_never_stop_the_source(datagrams, cuts):
    """Arbitrary datagrams, and valid ones cut short, are dropped or ignored; the glove's next messages come through."""
    valid = build_msg("/glove/readings", [1.5, 2.5, 3.5]).dgram
    port = free_udp_port()
    glove = OscGloveSource(port, "127.0.0.1", channels=3, rate_hz=100.0, stale_after_s=5.0)
    with glove as source, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        source.start(SessionClock())
        for data, cut in zip(datagrams, cuts):
            s.sendto(data, ("127.0.0.1", port))
            s.sendto(valid[: cut % len(valid)] + data[:8], ("127.0.0.1", port))
        for _ in range(5):
            s.sendto(valid, ("127.0.0.1", port))
        # Until the five valid messages sent last have come through (after all the others: loopback keeps the order).
        out = _collect(
            source, lambda out: len(out) >= 5 and all(o.fields["readings"].tolist() == [1.5, 2.5, 3.5] for o in out[-5:])
        )
        status = source.status()
    assert status.connected and status.reconnects == 0
    assert len(out) >= 5 and all(np.array_equal(o.fields["readings"], [1.5, 2.5, 3.5]) for o in out[-5:])


def test_osc_without_messages_is_a_source_error():
    with pytest.raises(SourceError, match="no OSC message"):
        OscGloveSource(free_udp_port(), "127.0.0.1", first_message_timeout_s=0.2).start(SessionClock())


# --------------------------------------------------------------------------- RealSense


def _camera(n: int = 40, fps: float = 50.0, **options) -> FakeRealSense:
    frames = np.random.default_rng(5).integers(0, 12000, (n, 48, 64)).astype(np.uint16)
    frames[:, 0, 0] = np.arange(n)  # the frame's index
    return FakeRealSense(frames, fps, fx=476.0, fy=475.5, ppx=31.7, ppy=24.2, depth_scale_m=0.000125, serial="123", **options)


def test_realsense_metadata_and_frames_from_the_stand_in():
    from handfusion.camera import intrinsics_from_metadata

    camera = _camera()
    clock = SessionClock()
    camera.start(at=clock.start + LEAD_S)
    with RealSenseSource("123", 64, 48, 50, backend=camera) as source:
        source.start(clock)
        assert source.metadata["camera"] == {
            "width": 64,
            "height": 48,
            "fx": 476.0,
            "fy": 475.5,
            "cx": 31.7,
            "cy": 24.2,
            "depth_unit_mm": 0.125,
            "min_depth_mm": 150.0,
            "max_depth_mm": 1500.0,
            "frame": "x right, y down, z forward",
            "model": "Intel RealSense SR305",
            "serial": "123",
        }
        assert dict(source.streams[0].fields) == {"depth": ("uint16", (48, 64))}
        out = _collect(source, _through(39))
        status = source.status()
    intr = intrinsics_from_metadata(source.metadata)
    assert (intr.width, intr.height, intr.depth_unit_mm) == (64, 48, 0.125)
    index = np.array([int(s.fields["depth"][0, 0]) for s in out])
    np.testing.assert_array_equal(index, camera.delivered)
    # Frames the camera made while the reader was busy are counted, not silently lost.
    assert len(index) >= 20 and index.max() - index.min() + 1 == len(index) + status.dropped
    np.testing.assert_array_equal(np.stack([s.fields["depth"] for s in out]), camera.frames[index])
    _check_times(out, index, camera.times_s + LEAD_S, clock)


def test_realsense_restarts_after_a_stall_and_after_the_camera_vanishes():
    camera = _camera(n=120)
    clock = SessionClock()
    camera.start(at=clock.start)
    with RealSenseSource(None, 64, 48, 50, backend=camera, frame_timeout_s=0.15, first_frame_timeout_s=0.15, **FAST) as source:
        source.start(clock)
        out = _collect(source, _at_least(10))
        gap, stalled = _outage(source, camera.stall, camera.resume)
        out += gap + _collect(source, _status(source, lambda st: st.reconnects == 1))
        gap, unplugged = _outage(source, camera.unplug, camera.replug)
        out += gap
        out += _collect(source, _through(119))
        status = source.status()
    assert not stalled.connected and stalled.reconnects == 0
    assert not unplugged.connected and unplugged.reconnects == 1
    assert status.connected and status.reconnects == 2 and camera.starts >= 3
    t = np.array([s.timestamp for s in out])
    assert (np.diff(t) > 0).all()
    index = np.array([int(s.fields["depth"][0, 0]) for s in out])
    assert index.max() == 119 and (np.diff(index) > 0).all()


def test_realsense_errors_at_start(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # as if it were not installed
    with pytest.raises(SourceError, match=re.escape("pip install handfusion[realsense]")):
        RealSenseSource().start(SessionClock())
    with pytest.raises(SourceError, match="640x480"):
        RealSenseSource(backend=_camera()).start(SessionClock())  # the stand-in only has 64x48
    with pytest.raises(SourceError, match="RealSense 999"):
        RealSenseSource("999", 64, 48, backend=_camera()).start(SessionClock())


# --------------------------------------------------------------------------- what every source does


class _HostClock:
    """A host clock the test owns, and a condition wait on it that lets its timeout pass at once."""

    def __init__(self):
        self.now, self.waits = 1000.0, []

    def __call__(self) -> float:
        return self.now

    def wait(self, timeout: float) -> bool:
        self.waits.append(timeout)
        self.now += timeout
        return False  # nothing arrived


def test_poll_waits_no_longer_than_asked_and_close_is_prompt(monkeypatch):
    silent = SerialDeviceEmulator(Header.glove(2, 60.0), [], [])
    with silent.start():
        host = _HostClock()
        source = SerialGloveSource(silent.path, monotonic=host)
        source.start(SessionClock())
        with monkeypatch.context() as m:
            m.setattr(source._cond, "wait", host.wait)
            for timeout in (0.0, 0.05, 0.2):
                host.waits.clear()
                assert source.poll(timeout) == []
                assert host.waits == pytest.approx([timeout] if timeout else [])  # one wait, for what was asked
        # close() wakes a poll that waits (on the real clock now): it returns with nothing at once.
        got, polling = [], threading.Event()
        source._monotonic = time.monotonic
        waiter = threading.Thread(target=lambda: polling.set() or got.append(source.poll(600.0)))
        waiter.start()
        assert polling.wait(30)
        with source._cond:  # the poll is waiting once it has let go of the condition's lock
            pass
        source.close()
        waiter.join(30)  # a guard against a hang only
        assert not waiter.is_alive() and got == [[]]
        assert not source._thread.is_alive() and not source.status().connected


def test_a_source_not_polled_keeps_the_newest_samples():
    times = np.arange(100) / 500.0
    readings = _indexed_readings(100, 2)
    clock = SessionClock()
    with SerialDeviceEmulator.glove(times, readings) as emu:
        emu.start(at=clock.start + LEAD_S)
        with SerialGloveSource(emu.path, queue_size=10) as source:
            source.start(clock)
            with source._cond:  # notified at each batch the reader queues; the timeout only guards against a hang
                assert source._cond.wait_for(lambda: len(source._queue) + source._dropped == 100, timeout=30)
            out = source.poll(0.0)
            status = source.status()
    rows = [int(s.fields["readings"][0]) for s in out]
    assert rows == list(range(90, 100))
    assert status.dropped == 90 and any("not polled fast enough" in i for i in status.issues)


# --------------------------------------------------------------------------- specs


@pytest.mark.parametrize(
    "text, expected",
    [
        ("glove=serial:/dev/ttyUSB0", ("glove", "serial", "/dev/ttyUSB0", None, None)),
        ("glove=serial:/dev/serial/by-id/usb-x@921600", ("glove", "serial", "/dev/serial/by-id/usb-x", None, 921600)),
        ("imu=serial:COM3@57600", ("imu", "serial", "COM3", None, 57600)),
        ("glove=osc:9000", ("glove", "osc", "0.0.0.0", 9000, None)),
        ("glove=osc:127.0.0.1:9001", ("glove", "osc", "127.0.0.1", 9001, None)),
        ("depth=realsense", ("depth", "realsense", "", None, None)),
        ("depth=realsense:817612070123", ("depth", "realsense", "817612070123", None, None)),
        ("imu=emulate:out/session.mcap", ("imu", "emulate", "out/session.mcap", None, None)),
        ("emulate:s.mcap", ("all", "emulate", "s.mcap", None, None)),
    ],
)
def test_source_specs_parse(text, expected):
    spec = parse_source_spec(text)
    assert (spec.kind, spec.transport, spec.target, spec.port, spec.baudrate) == expected
    assert spec.text == text


@pytest.mark.parametrize(
    "text, words",
    [
        ("glove", "no KIND="),
        ("hand=serial:/dev/x", "unknown kind 'hand'"),
        ("glove=serial:", "no port path"),
        ("glove=serial:/dev/x@12", "baud rate 12"),
        ("glove=osc:host:port", "'port' is not a UDP port"),
        ("glove=osc:70000", "'70000' is not a UDP port"),
        ("imu=osc:9000", "imu cannot come from 'osc'"),
        ("depth=serial:/dev/x", "depth cannot come from 'serial'"),
        ("depth=emulate:", "no recording"),
    ],
)
def test_bad_source_specs_say_what_is_wrong(text, words):
    with pytest.raises(SpecError) as info:
        parse_source_spec(text)
    message = str(info.value)
    assert words in message and f"source spec {text!r}" in message and "\n" not in message
    with pytest.raises(argparse.ArgumentTypeError):
        source_spec(text)


def _small_session(path, duration_s: float = 0.6):
    """A tiny recording of every device stream, each sample's index in its first value."""
    t_glove = np.arange(int(duration_s * 100)) / 100.0
    t_imu = np.arange(int(duration_s * 200)) / 200.0
    t_depth = np.arange(int(duration_s * 40)) / 40.0
    glove = _indexed_readings(len(t_glove), 5)
    imu = np.random.default_rng(2).normal(0, 1, (len(t_imu), 3)).astype(np.float32)
    imu[:, 0] = np.arange(len(t_imu))
    depth = np.random.default_rng(4).integers(0, 8000, (len(t_depth), 24, 32)).astype(np.uint16)
    depth[:, 0, 0] = np.arange(len(t_depth))
    imu_spec = {"gyro": ("float32", (3,)), "accel": ("float32", (3,)), "mag": ("float32", (3,))}
    streams = [
        StreamSpec("glove", {"readings": ("float32", (5,))}, 100.0, {"readings": "pF"}),
        StreamSpec("imu/hand", imu_spec, 200.0),
        StreamSpec("imu/forearm", imu_spec, 200.0),
        StreamSpec("depth", {"depth": ("uint16", (24, 32))}, 40.0, {"depth": "depth_unit"}),
    ]
    placements = [p.to_dict() for p in DEFAULT_PLACEMENTS[:2]]
    camera = {
        "width": 32,
        "height": 24,
        "fx": 30.0,
        "fy": 30.0,
        "cx": 15.5,
        "cy": 11.5,
        "depth_unit_mm": 0.125,
        "min_depth_mm": 150.0,
        "max_depth_mm": 1000.0,
        "frame": "x right, y down, z forward",
    }
    meta = {"camera": camera, "imus": {"rate_hz": 200.0, "placements": placements}, "glove": {"rate_hz": 100.0}}
    with RecordingWriter(path, meta, streams) as w:
        w.write("glove", t_glove, readings=glove)
        for segment in ("hand", "forearm"):
            w.write(f"imu/{segment}", t_imu, gyro=imu, accel=imu * 2, mag=imu * 3)
        w.write("depth", t_depth, depth=depth)
    return read_recording(path)


@pytest.mark.slow  # plays a session in real time
def test_emulated_session_records_what_the_recording_holds(tmp_path):
    """``emulate:`` sources through the live pipeline into a new recording: the same samples back."""
    from handfusion.live.pipeline import Pipeline

    original = _small_session(tmp_path / "in.mcap")
    sources = open_sources([f"emulate:{tmp_path / 'in.mcap'}"])
    assert [s.name.split("=")[0] for s in sources] == ["glove", "imu", "depth"]
    summary = Pipeline(sources, record_path=str(tmp_path / "out.mcap")).run(duration_s=4.0)
    assert summary.wall_s < 3.5  # it ended with the recording, not the duration
    copy = read_recording(tmp_path / "out.mcap")
    camera = {k: copy.metadata["camera"][k] for k in original.metadata["camera"]}
    assert camera == original.metadata["camera"]
    assert copy.metadata["imus"]["placements"] == original.metadata["imus"]["placements"]
    assert copy.metadata["glove"]["channels"] == 5
    for name, key in (("glove", "readings"), ("imu/hand", "gyro"), ("imu/forearm", "gyro"), ("depth", "depth")):
        a, b = original.streams[name], copy.streams[name]
        rows = (b[key][:, 0] if name != "depth" else b[key][:, 0, 0]).astype(int)
        if name == "depth":  # a camera's frames may be dropped while the reader is behind
            assert len(rows) >= 0.8 * len(a), name
        else:  # a serial device's lines wait for the reader to open the port: none lost
            np.testing.assert_array_equal(rows, np.arange(len(a)), err_msg=name)
        for field in a.spec.fields:
            np.testing.assert_array_equal(b[field], a[field][rows])
        delay = b.timestamps - a.timestamps[rows]  # the recording's time 0 is the session clock's
        assert (np.diff(b.timestamps) > 0).all() and delay.min() >= -1e-3 and delay.max() < 1.0, name
        assert np.isclose(np.diff(b.timestamps), np.diff(a.timestamps[rows]), rtol=0, atol=1e-5).mean() > 0.8, name


def test_an_emulated_device_at_its_recordings_end_is_finished_not_lost():
    from types import SimpleNamespace

    from handfusion.devices.specs import EmulatedSource

    lost_and_back = "device lost (TimeoutError: no frame for 1 s); reconnecting"
    reader = SimpleNamespace(
        name="depth=emulate:s.mcap",
        queued=0,
        status=lambda: SourceStatus(False, 90, issues=(lost_and_back, "a frame of 10x10 px", lost_and_back)),
    )
    emulator = SimpleNamespace(finished=False)
    source = EmulatedSource(reader, emulator)
    assert source.status().issues[-1] == lost_and_back and not source.status().finished  # still playing: a real loss
    emulator.finished = True
    st = source.status()
    # The reader giving up after the last frame is the end; the loss it came back from stays.
    assert st.finished and st.issues == (lost_and_back, "a frame of 10x10 px")


def test_emulate_specs_name_what_is_missing(tmp_path):
    path = tmp_path / "glove_only.mcap"
    with RecordingWriter(path, {}, [StreamSpec("glove", {"readings": ("float32", (2,))}, 60.0)]) as w:
        w.write("glove", np.arange(3) / 60.0, readings=np.ones((3, 2)))
    with pytest.raises(SpecError, match="glove_only.mcap has no depth samples"):
        open_sources([f"depth=emulate:{path}"])
    with pytest.raises(SpecError, match="one device twice"):
        open_sources(["glove=serial:/dev/a", "glove=serial:/dev/a"])


# --------------------------------------------------------------------------- handfusion devices


def _devices(argv) -> int:
    from handfusion.cli import run_command
    from handfusion.devices.cli import add_commands

    parser = argparse.ArgumentParser(prog="handfusion")
    add_commands(parser.add_subparsers(dest="command", required=True))
    return run_command(parser.parse_args(["devices", *argv]))


def test_devices_command_lists_and_probes(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    _small_session(tmp_path / "s.mcap", duration_s=0.4)
    assert _devices(["--probe", f"glove=emulate:{tmp_path / 's.mcap'}", "--seconds", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "serial ports:" in out and "pip install handfusion[realsense]" in out
    samples = int(re.search(r"glove: (\d+) samples", out).group(1))
    assert 30 <= samples <= 40 and "channels': 5" in out
    assert _devices(["--probe", f"depth=emulate:{tmp_path / 'missing.mcap'}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("handfusion devices: error: ") and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit) as info:
        _devices(["--probe", "glove=bogus:1"])
    assert info.value.code == 2
