"""A glove streaming OSC over UDP, as commercial stretch-sensing gloves do (python-osc's UDP server).

One message per sample at ``address`` (default ``/glove/readings``) with one float (or int)
argument per channel, pF; a NaN or nil (``N``) argument is a missing sensor.  A message inside
a bundle takes the bundle's time tag as its device time (mapped onto the session clock); a bare
message, its arrival time.  The channel count is the first message's (or ``channels``); a
message with another count (a glove swapped) is dropped, with an issue.  UDP has no connection:
the source reports ``connected=False`` after ``stale_after_s`` without a message and counts a
reconnect when messages come again.
"""

from __future__ import annotations

import time

import numpy as np

from ..io.recording.schema import StreamSpec
from .protocol import rate_from_times
from .reader import ReaderSource
from .samples import Sample, SourceError

DEFAULT_ADDRESS = "/glove/readings"


def _pythonosc():
    try:
        from pythonosc import dispatcher, osc_bundle, osc_message, osc_server
    except ImportError:
        raise SourceError("OSC gloves need python-osc: pip install handfusion[devices]") from None
    return dispatcher, osc_bundle, osc_message, osc_server


def _messages(content, osc_bundle, tag=None):
    """``(time tag or None, message)`` of every message in a parsed bundle or message."""
    if isinstance(content, osc_bundle.OscBundle):
        own = None if content.timestamp == 0 else float(content.timestamp)  # 0: "immediately"
        for item in content:
            yield from _messages(item, osc_bundle, own if own is not None else tag)
    else:
        yield tag, content


class OscGloveSource(ReaderSource):
    """A glove's OSC messages on UDP ``host:port``: the ``glove`` stream, ``readings (S,)`` float32 pF.

    Args:
        port: the UDP port to listen on (0: any free one; see :attr:`port`).
        host: the interface (default all: a glove on the network sends to this machine).
        channels, rate_hz: the glove's, when known; otherwise taken from its first messages.
        first_message_timeout_s: how long :meth:`start` waits for the first message.
        stale_after_s: silence after which the glove counts as disconnected.

    Metadata: ``{"glove": {"channels": S, "rate_hz", "device", "port"}}``.
    """

    def __init__(
        self,
        port: int,
        host: str = "0.0.0.0",
        *,
        address: str = DEFAULT_ADDRESS,
        channels: int | None = None,
        rate_hz: float | None = None,
        first_message_timeout_s: float = 2.0,
        stale_after_s: float = 0.5,
        name: str | None = None,
        **reader_options,
    ):
        super().__init__(name or f"glove=osc:{host}:{port}", **reader_options)
        self.host, self.port, self.address = host, int(port), address
        self.channels, self.rate_hz = channels, rate_hz
        self.first_message_timeout_s, self.stale_after_s = float(first_message_timeout_s), float(stale_after_s)
        self._inbox: list[tuple[float | None, list, float]] = []  # (time tag, arguments, host time)
        self._last_message = 0.0
        self._count_reported: set[int] = set()
        self._message_no = 0

    def _open(self, first: bool):
        dispatcher, osc_bundle, osc_message, osc_server = _pythonosc()
        source = self

        class Collector(dispatcher.Dispatcher):
            """Keeps every message with its bundle's time tag (python-osc's own dispatch would sleep
            until future time tags and replace past ones with the arrival time)."""

            def call_handlers_for_packet(self, data, client_address):
                source._collect(data, osc_bundle, osc_message)
                return []

        class Server(osc_server.BlockingOSCUDPServer):
            def verify_request(self, request, client_address):
                return True  # garbage reaches the collector, which counts it

        try:
            server = Server((self.host, self.port), Collector(), timeout=0.05)
        except OSError as exc:
            raise SourceError(f"cannot listen for OSC on UDP {self.host}:{self.port} ({exc.strerror or exc})") from None
        self.port = server.server_address[1]
        self.device_clock.reset()
        if first:
            try:
                self._configure(server)
            except BaseException:
                server.server_close()
                raise
        self._last_message = time.monotonic()
        return server

    def _configure(self, server) -> None:
        """The stream from ``channels`` and ``rate_hz``, or what the first messages show."""
        start = time.monotonic()
        while (self.channels is None or self.rate_hz is None) and time.monotonic() - start < self.first_message_timeout_s:
            server.handle_request()
            if self._inbox and (self.rate_hz is not None or len(self._inbox) >= 5 or time.monotonic() - start > 0.5):
                break
        if self.channels is None:
            if not self._inbox:
                raise SourceError(
                    f"no OSC message at {self.address} on UDP {self.host}:{self.port} within {self.first_message_timeout_s:g} s"
                )
            self.channels = len(self._inbox[0][1])
        if self.rate_hz is None:
            self.rate_hz = rate_from_times([tag if tag is not None else host for tag, _, host in self._inbox], 60.0)
        self._streams = [StreamSpec("glove", {"readings": ("float32", (self.channels,))}, self.rate_hz, {"readings": "pF"})]
        self._metadata = {
            "glove": {
                "channels": self.channels,
                "rate_hz": self.rate_hz,
                "device": f"OSC {self.address}",
                "port": f"udp:{self.host}:{self.port}",
            }
        }
        self._push(self._samples())

    def _collect(self, data: bytes, osc_bundle, osc_message) -> None:
        host_t = self._now()
        self._message_no += 1
        try:
            if osc_bundle.OscBundle.dgram_is_bundle(data):
                found = list(_messages(osc_bundle.OscBundle(data), osc_bundle))
            else:
                found = [(None, osc_message.OscMessage(data))]
        except Exception as exc:  # noqa: BLE001 - python-osc raises several kinds on garbage
            self._drop(f"packet {self._message_no}: not OSC ({type(exc).__name__})")
            return
        for tag, message in found:
            if message.address == self.address:
                self._inbox.append((tag, message.params, host_t))

    def _read(self, server) -> list[Sample]:
        server.timeout = 0.05
        server.handle_request()
        server.timeout = 0.0
        for _ in range(256):  # a burst: take what is there without waiting
            before = self._message_no
            server.handle_request()
            if self._message_no == before:
                break
        now = time.monotonic()
        if self._inbox:
            self._last_message = now
        elif self._connected and now - self._last_message > self.stale_after_s:
            self._set_connected(False, f"no OSC message for {self.stale_after_s:g} s")
        return self._samples()

    def _samples(self) -> list[Sample]:
        out = []
        inbox, self._inbox = self._inbox, []
        for tag, params, host_t in inbox:
            readings = _readings(params)
            if readings is None:
                self._drop(f"a message at {self.address} with arguments that are not numbers")
                continue
            if len(readings) != self.channels:
                first = len(readings) not in self._count_reported
                self._count_reported.add(len(readings))
                self._drop(
                    f"messages with {len(readings)} values, the glove had {self.channels} (another glove?): dropped"
                    if first
                    else None
                )
                continue
            out.append(Sample("glove", self._stamp("glove", tag, host_t), {"readings": readings}))
        return out

    def _close(self, server) -> None:
        server.server_close()


def _readings(params: list) -> np.ndarray | None:
    """OSC arguments as float32 readings (nil: NaN), or None if any is not a number."""
    if not all(p is None or (isinstance(p, (int, float)) and not isinstance(p, bool)) for p in params):
        return None
    return np.array([np.nan if p is None else p for p in params], np.float32) if params else None


__all__ = ["OscGloveSource", "DEFAULT_ADDRESS"]
