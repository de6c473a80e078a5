"""Stand-ins for the devices, so that every source can run (and be tested) without hardware.

- :class:`SerialDeviceEmulator`: a serial device on a pseudo-terminal that plays protocol lines
  (a glove's or an IMU board's, from arrays or a recording) in real time, answers the header
  query, and can be unplugged (:meth:`~SerialDeviceEmulator.disconnect`) and plugged back in.
- :class:`OscGloveSender`: a glove streaming OSC over UDP (loopback by default).
- :class:`FakeRealSense`: stands in for the ``pyrealsense2`` module with the calls
  :class:`~handfusion.devices.realsense.RealSenseSource` makes; frames can stall or the camera
  vanish and return.

Each plays sample ``i`` at ``times_s[i]`` seconds after :meth:`start` (``at``: a
``time.monotonic()`` origin shared by several emulators, e.g. a session clock's ``start``).

One module each: ``playback`` (the real-time clock they share), ``serial_device``, ``osc_glove``
and ``realsense``.  The names below are the package's public ones.
"""

from .osc_glove import OscGloveSender, free_udp_port
from .realsense import FakeRealSense
from .serial_device import SerialDeviceEmulator

__all__ = ["SerialDeviceEmulator", "OscGloveSender", "FakeRealSense", "free_udp_port"]
