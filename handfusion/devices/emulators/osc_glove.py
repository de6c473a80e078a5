"""An emulated OSC glove: :class:`OscGloveSender` streams readings over UDP, in bundles time-tagged
on the glove's clock, and can go out of range and come back.

:func:`free_udp_port` finds a port for it to send to.
"""

from __future__ import annotations

import socket
import time

import numpy as np

from .playback import _Player


class OscGloveSender(_Player):
    """A glove streaming ``readings (n, S)`` pF over OSC/UDP to ``host:port``, one message
    ``address f f ... f`` per sample at ``times_s``.

    With ``bundle`` (default) each message goes in a bundle whose time tag is the sample's time
    on the glove's clock: ``times_s`` plus ``device_clock_offset_s`` (default: the wall clock at
    :meth:`start`, as an NTP-synced glove's).  :meth:`disconnect` stops sending (the glove goes
    out of range); :meth:`reconnect` resumes.
    """

    def __init__(
        self,
        port: int,
        times_s,
        readings,
        *,
        host: str = "127.0.0.1",
        address: str = "/glove/readings",
        bundle: bool = True,
        device_clock_offset_s: float | None = None,
        speed: float = 1.0,
    ):
        super().__init__(times_s, speed)
        self.readings = np.asarray(readings, np.float32)
        if self.readings.ndim != 2 or len(self.readings) != len(self.times_s):
            raise ValueError(f"readings must be (n, S) for {len(self.times_s)} times, got {self.readings.shape}")
        self.host, self.port, self.address, self.bundle = host, int(port), address, bool(bundle)
        self.device_clock_offset_s = device_clock_offset_s
        self._socket = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
        self._connected = True

    def start(self, at: float | None = None) -> OscGloveSender:
        if self.device_clock_offset_s is None:
            self.device_clock_offset_s = time.time()
        return super().start(at)

    def disconnect(self) -> None:
        with self._lock:
            self._connected = False

    def reconnect(self) -> None:
        with self._lock:
            self._connected = True

    def device_time_s(self, i: int) -> float:
        """The glove's clock at sample ``i`` (the bundle's time tag), s."""
        return float(self.times_s[i]) + float(self.device_clock_offset_s or 0.0)

    def packet(self, i: int):
        """The OSC message or bundle of sample ``i``."""
        from pythonosc.osc_bundle_builder import OscBundleBuilder
        from pythonosc.osc_message_builder import OscMessageBuilder

        builder = OscMessageBuilder(self.address)
        for value in self.readings[i].tolist():
            builder.add_arg(value, "f")
        message = builder.build()
        if not self.bundle:
            return message
        bundle = OscBundleBuilder(self.device_time_s(i))
        bundle.add_content(message)
        return bundle.build()

    def _send(self, i: int) -> bool:
        if not self._connected:
            return False
        try:
            self.send_raw(self.packet(i).dgram)
        except OSError:
            return False
        return True

    def send_raw(self, data: bytes) -> None:
        """Send a datagram as it is (garbage, another glove's message)."""
        self._socket.sendto(data, (self.host, self.port))

    def close(self) -> None:
        super().close()
        self._socket.close()


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port nobody listens on now (for tests and emulated sessions)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]
