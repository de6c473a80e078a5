"""Source specs from the command line, and the sources they name.

::

    glove=serial:PATH[@BAUD]      a glove on a serial port (default 115200 baud)
    glove=osc:[HOST:]PORT         a glove streaming OSC to this machine's UDP PORT (HOST: the interface)
    imu=serial:PATH[@BAUD]        an IMU board on a serial port
    depth=realsense[:SERIAL]      a RealSense camera (the first found, or the one with this serial number)
    KIND=emulate:SESSION.mcap     KIND (glove, imu or depth) of a recording, played in real time through
                                  its device emulator (a pty serial device, a stand-in RealSense)
    emulate:SESSION.mcap          every device of the recording so

:func:`open_sources` makes the sources (not started: ``start(clock)`` opens them).  A bad spec
is a :class:`SpecError` naming it, in one line.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import SpecError
from ..io.recording.reader import read_recording
from .samples import Sample, SessionClock, SourceStatus

KINDS = ("glove", "imu", "depth")
FORMS = {
    "glove": "glove=serial:PATH[@BAUD], glove=osc:[HOST:]PORT or glove=emulate:SESSION.mcap",
    "imu": "imu=serial:PATH[@BAUD] or imu=emulate:SESSION.mcap",
    "depth": "depth=realsense[:SERIAL] or depth=emulate:SESSION.mcap",
}


@dataclass(frozen=True)
class SourceSpec:
    """One parsed spec: ``kind`` (glove, imu, depth, or ``"all"`` for a bare ``emulate:``),
    ``transport`` (serial, osc, realsense, emulate) and its ``target`` (a port path, an OSC
    host, a camera serial, a recording path); ``port`` (OSC) and ``baudrate`` (serial) where given."""

    text: str
    kind: str
    transport: str
    target: str = ""
    port: int | None = None
    baudrate: int | None = None


def parse_source_spec(text: str) -> SourceSpec:
    """A :class:`SourceSpec` from ``text`` (see the module's docstring); :class:`SpecError` if it is not one."""
    text = str(text).strip()

    def bad(why: str, kind: str | None = None) -> SpecError:
        forms = FORMS[kind] if kind else "; ".join(FORMS.values())
        return SpecError(f"source spec {text!r}: {why} (expected {forms})")

    kind, eq, rest = text.partition("=")
    if not eq:
        if text.startswith("emulate:"):
            kind, rest = "all", text
        else:
            raise bad("no KIND= in front")
    elif kind not in KINDS:
        raise bad(f"unknown kind {kind!r}, expected {', '.join(KINDS)}")
    transport, _, arg = rest.partition(":")
    if transport == "emulate":
        if not arg:
            raise bad("no recording after emulate:", None if kind == "all" else kind)
        return SourceSpec(text, kind, "emulate", arg)
    if kind == "all":
        raise bad("no KIND= in front")
    if kind in ("glove", "imu") and transport == "serial":
        path, baud = arg, None
        head, at, tail = arg.rpartition("@")
        if at and tail.isdigit():
            path, baud = head, int(tail)
            if not 50 <= baud <= 20_000_000:
                raise bad(f"baud rate {baud} is out of range", kind)
        if not path:
            raise bad("no port path after serial:", kind)
        return SourceSpec(text, kind, "serial", path, baudrate=baud)
    if kind == "glove" and transport == "osc":
        host, _, port_text = arg.rpartition(":")
        if not port_text.isdigit() or not 0 < int(port_text) < 65536:
            raise bad(f"{port_text!r} is not a UDP port (1-65535)", kind)
        return SourceSpec(text, kind, "osc", host.strip("[]") or "0.0.0.0", port=int(port_text))
    if kind == "depth" and transport == "realsense":
        return SourceSpec(text, kind, "realsense", arg)
    raise bad(f"{kind} cannot come from {transport or 'nothing'!r}", kind)


def source_spec(text: str) -> SourceSpec:
    """An argparse ``type=`` for ``-s/--source``: bad specs end in one line and exit code 2."""
    try:
        return parse_source_spec(text)
    except SpecError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def open_sources(specs, *, depth_size: tuple[int, int] = (640, 480), depth_fps: int = 30) -> list:
    """The sources ``specs`` name (strings or :class:`SourceSpec`), not yet started.

    ``emulate:`` specs read their recording now (once per file) and start their emulators
    when started, all on the session clock's origin so that their streams line up as recorded.
    ``depth_size`` (width, height) and ``depth_fps`` configure RealSense cameras.
    """
    parsed = [s if isinstance(s, SourceSpec) else parse_source_spec(s) for s in specs]
    if not parsed:
        raise SpecError("no source specs given")
    recordings: dict[str, object] = {}
    sources = []
    for spec in parsed:
        if spec.transport == "emulate":
            path = str(Path(spec.target))
            if path not in recordings:
                recordings[path] = read_recording(path)  # RecordingError names the file
            sources += _emulated(spec, recordings[path])
        else:
            sources.append(_device(spec, depth_size, depth_fps))
    names = [s.name for s in sources]
    if len(set(names)) != len(names):
        raise SpecError(f"source specs name one device twice: {', '.join(n for n in names if names.count(n) > 1)}")
    return sources


def _device(spec: SourceSpec, depth_size, depth_fps):
    if spec.transport == "serial":
        from .serial import DEFAULT_BAUD, SerialGloveSource, SerialImuSource

        cls = SerialGloveSource if spec.kind == "glove" else SerialImuSource
        return cls(spec.target, spec.baudrate or DEFAULT_BAUD, name=spec.text)
    if spec.transport == "osc":
        from .osc import OscGloveSource

        return OscGloveSource(spec.port, spec.target, name=spec.text)
    from .realsense import RealSenseSource

    return RealSenseSource(spec.target or None, *depth_size, depth_fps, name=spec.text)


def _emulated(spec: SourceSpec, recording) -> list:
    """The emulated sources of ``spec``: the device emulator of each kind, and the source reading it."""
    from ..wearable import ImuPlacement
    from .emulators.realsense import FakeRealSense
    from .emulators.serial_device import SerialDeviceEmulator
    from .realsense import RealSenseSource
    from .serial import SerialGloveSource, SerialImuSource

    streams = recording.streams
    has = {
        "glove": "glove" in streams and len(streams["glove"]) > 0,
        "imu": any(n.startswith("imu/") and len(s) > 0 for n, s in streams.items()),
        "depth": "depth" in streams and len(streams["depth"]) > 0,
    }
    kinds = [k for k in KINDS if has[k]] if spec.kind == "all" else [spec.kind]
    if not kinds or not all(has[k] for k in kinds):
        missing = spec.kind if spec.kind != "all" else "glove, imu or depth"
        raise SpecError(f"source spec {spec.text!r}: {Path(recording.path).name} has no {missing} samples to emulate")
    out = []
    for kind in kinds:
        label = spec.text if spec.kind != "all" else f"{kind}={spec.text}"
        if kind == "depth":
            device = FakeRealSense.from_recording(recording)
            h, w = device.frames.shape[1:]
            recorded = recording.metadata.get("camera") or {}
            source = RealSenseSource(
                None,
                w,
                h,
                round(device.fps),
                backend=device,
                name=label,
                min_depth_mm=recorded.get("min_depth_mm"),
                max_depth_mm=recorded.get("max_depth_mm"),
            )
        else:
            device = SerialDeviceEmulator.from_recording(recording, kind, hold_until_query=True)
            if kind == "glove":
                source = SerialGloveSource(device.path, name=label)
            else:
                placements = (recording.metadata.get("imus") or {}).get("placements")
                options = {"placements": [ImuPlacement.from_dict(p) for p in placements]} if placements else {}
                source = SerialImuSource(device.path, name=label, **options)
        out.append(EmulatedSource(source, device))
    return out


class EmulatedSource:
    """A source reading a device emulator it starts and stops with itself.  ``finished`` once the
    emulator has played everything and the last samples have been handed on."""

    def __init__(self, source, emulator):
        self.source, self.emulator = source, emulator
        self.name = source.name
        self._done_at: float | None = None

    @property
    def streams(self):
        return self.source.streams

    @property
    def metadata(self) -> dict:
        return self.source.metadata

    @property
    def finished(self) -> bool:
        if not self.emulator.finished:
            return False
        if self._done_at is None:
            self._done_at = time.monotonic()
        # The last lines or frames need a moment to arrive.
        return time.monotonic() - self._done_at > 0.5 and self.source.queued == 0

    def start(self, clock: SessionClock) -> None:
        self.emulator.start(at=clock.start)
        try:
            self.source.start(clock)
        except BaseException:
            self.emulator.close()
            raise

    def poll(self, timeout_s: float = 0.0) -> list[Sample]:
        return self.source.poll(timeout_s)

    def status(self) -> SourceStatus:
        """The reader's status; once the emulator has played everything, ``finished``, and the reader
        giving up on a device that sends nothing more is the recording's end, not a lost device (a loss
        it came back from stays listed)."""
        st = self.source.status()
        if not self.emulator.finished:
            return st
        issues = st.issues
        if not st.connected and issues and issues[-1].startswith("device lost"):
            issues = issues[:-1]
        return dataclasses.replace(st, issues=issues, finished=True)

    def close(self) -> None:
        self.source.close()
        close = getattr(self.emulator, "close", None)
        if close is not None:
            close()


__all__ = ["SourceSpec", "SpecError", "parse_source_spec", "source_spec", "open_sources", "EmulatedSource", "KINDS"]
