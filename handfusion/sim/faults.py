"""Sensor trouble, injected: faults as value objects, applied to a session's streams, and the
sequence of deliveries a tracker is fed (deterministic from a seed).

A :class:`Fault` hits one input stream (``glove``, ``imu/<segment>``, ``depth``; ``imu`` for all
three IMUs) over a window ``[start_s, start_s + duration_s)`` of its true sample times:

============== ==========================================================================
kind           what the tracker receives for the samples in the window
============== ==========================================================================
dropout        nothing (the samples are lost)
stall          the last values before the window again, with fresh timestamps (frozen sensor)
nan            NaN in every float field (``fraction`` of the samples); 0 in integer fields
               (a depth pixel without a return)
garbage        ``mode="bits"``: random bit patterns, what a corrupted packet decodes to (mostly
               huge, tiny, inf or NaN); ``"saturated"``: every value pinned at the full scale
               (random sign where the range is symmetric); ``"uniform"``: uniform over
               ``[low, high]`` (default the full scale, so mostly plausible values)
clock_jump     timestamps ``offset_s`` ahead (the device's clock leapt; for ``duration_s``, then back)
clock_backwards timestamps ``offset_s`` behind
late           ``fraction`` of the samples delivered ``delay_s`` after their time, i.e. after later ones
duplicate      ``fraction`` of the samples delivered twice, the copy ``delay_s`` after the original
============== ==========================================================================

:meth:`Feed.from_streams` turns :class:`StreamSamples` (e.g. :func:`streams_from_recording`) and
faults into a :class:`Feed`: every delivery with its arrival time, the timestamp it carries and
the sample it carries, in arrival order; :meth:`Feed.push` pushes it into a tracker.  Each stream
arrives in its own time order after ``latency_s`` of jitter at most, the IMUs in packets of
``imu_packet`` samples; only the faults reorder, repeat or drop deliveries.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from ..errors import FaultError
from .imu import ImuNoise

#: The kinds of :class:`Fault`, with their parameters' defaults.
FAULT_KINDS: Mapping[str, Mapping] = MappingProxyType(
    {
        "dropout": {},
        "stall": {},
        "nan": {"fraction": 1.0},
        "garbage": {"mode": "bits", "fraction": 1.0, "low": None, "high": None},
        "clock_jump": {"offset_s": 2.0},
        "clock_backwards": {"offset_s": 2.0},
        "late": {"delay_s": 0.1, "fraction": 0.5},
        "duplicate": {"delay_s": 0.0, "fraction": 1.0},
    }
)
#: The tracker's input streams, in the order their simultaneous deliveries are made.
INPUT_STREAMS: tuple[str, ...] = ("glove", "imu/hand", "imu/forearm", "imu/upper_arm", "depth")
GARBAGE_MODES = ("bits", "saturated", "uniform")

_IMU_RANGES = ImuNoise()
#: Full scale ``(low, high)`` of each field, in its own unit: what "saturated" pins a value at and
#: "uniform" draws from (glove pF; gyro rad/s, accelerometer m/s², magnetometer uT as the simulated
#: IMUs; depth-pose joints mm in the camera frame; depth frames in the depth unit).
FULL_SCALE: Mapping[str, tuple[float, float]] = MappingProxyType(
    {
        "readings": (0.0, 500.0),
        "gyro": (-_IMU_RANGES.gyro_range, _IMU_RANGES.gyro_range),
        "accel": (-_IMU_RANGES.accel_range, _IMU_RANGES.accel_range),
        "mag": (-_IMU_RANGES.mag_range, _IMU_RANGES.mag_range),
        "joints": (-1000.0, 1000.0),
        "confidence": (0.0, 1.0),
        "depth": (0.0, 65535.0),
    }
)


@dataclass(frozen=True, init=False)
class Fault:
    """One sensor fault: ``Fault(stream, kind, start_s, duration_s=inf, **params)`` (s; see the module table).

    Attributes:
        stream: an :data:`INPUT_STREAMS` name, or ``"imu"`` for all three IMUs.
        kind: one of :data:`FAULT_KINDS`.
        start_s, duration_s: the window of true sample times hit.
        params: the kind's parameters, defaults filled in.
    """

    stream: str
    kind: str
    start_s: float
    duration_s: float
    params: Mapping

    def __init__(self, stream: str, kind: str, start_s: float, duration_s: float = math.inf, **params):
        if stream not in INPUT_STREAMS and stream != "imu":
            raise FaultError(f"fault stream must be one of {', '.join(INPUT_STREAMS)} or imu, got {stream!r}")
        if kind not in FAULT_KINDS:
            raise FaultError(f"fault kind must be one of {', '.join(FAULT_KINDS)}, got {kind!r}")
        unknown = set(params) - set(FAULT_KINDS[kind])
        if unknown:
            raise FaultError(
                f"{kind} fault has no parameter {sorted(unknown)[0]!r} (it takes {', '.join(FAULT_KINDS[kind]) or 'none'})"
            )
        start_s, duration_s = float(start_s), float(duration_s)
        if not (math.isfinite(start_s) and duration_s > 0):
            raise FaultError(f"{kind} fault needs a finite start_s and a positive duration_s, got {start_s}, {duration_s}")
        full = {**FAULT_KINDS[kind], **params}
        for name in ("fraction",):
            if name in full and not 0.0 <= float(full[name]) <= 1.0:
                raise FaultError(f"{kind} fault: fraction must be in [0, 1], got {full[name]!r}")
        for name in ("delay_s", "offset_s"):
            if name in full and not (math.isfinite(float(full[name])) and float(full[name]) >= 0.0):
                raise FaultError(f"{kind} fault: {name} must be a non-negative number of seconds, got {full[name]!r}")
        if kind == "garbage" and full["mode"] not in GARBAGE_MODES:
            raise FaultError(f"garbage fault: mode must be one of {', '.join(GARBAGE_MODES)}, got {full['mode']!r}")
        for name, value in (
            ("stream", stream),
            ("kind", kind),
            ("start_s", start_s),
            ("duration_s", duration_s),
            ("params", MappingProxyType(full)),
        ):
            object.__setattr__(self, name, value)

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    @property
    def streams(self) -> tuple[str, ...]:
        """The input streams this fault hits."""
        return tuple(s for s in INPUT_STREAMS if s.startswith("imu/")) if self.stream == "imu" else (self.stream,)

    def window(self, timestamps) -> np.ndarray:
        """``(n,)`` bool: which of the true sample times ``timestamps (n,)`` s the fault hits."""
        t = np.asarray(timestamps, float)
        return (t >= self.start_s) & (t < self.end_s)

    def __str__(self) -> str:
        extra = "".join(f" {k}={v}" for k, v in self.params.items() if v is not None)
        return f"{self.stream} {self.kind} {self.start_s:g}-{self.end_s:g} s{extra}"


@dataclass(frozen=True, eq=False)
class StreamSamples:
    """One stream's samples: ``timestamps (n,)`` s and ``fields {name: (n, ...)}`` (as in a recording;
    a depth stream of poses has ``joints (n, 21, 3)`` mm, ``confidence (n, 21)``, ``hand_found (n,)``)."""

    name: str
    timestamps: np.ndarray
    fields: Mapping[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.timestamps)

    def shifted(self, offset_s: float) -> StreamSamples:
        """The same samples ``offset_s`` later."""
        return StreamSamples(self.name, self.timestamps + offset_s, self.fields)


def streams_from_recording(recording, depth_poses=None) -> dict[str, StreamSamples]:
    """The input streams of a loaded recording: ``glove``, ``imu/<segment>``, and ``depth`` as frames, or
    as poses when ``depth_poses`` (``joints (n, 21, 3)``, ``confidence (n, 21)``, ``hand_found (n,)``, one
    per depth frame, e.g. a :class:`~handfusion.sensors.depth.pose.DepthPoseSequence`) is given."""
    out = {}
    for name in INPUT_STREAMS:
        if name not in recording.streams or not len(recording.streams[name]):
            continue
        stream = recording.streams[name]
        if name == "depth" and depth_poses is not None:  # the frames themselves are not needed (nor read)
            fields = {
                "joints": np.asarray(depth_poses.joints, float),
                "confidence": np.asarray(depth_poses.confidence, float),
                "hand_found": np.asarray(depth_poses.hand_found, bool),
            }
            if len(fields["joints"]) != len(stream):
                raise FaultError(f"depth poses: {len(fields['joints'])} for {len(stream)} depth frames")
        else:
            fields = {k: np.asarray(v) for k, v in stream.fields.items()}
        out[name] = StreamSamples(name, np.asarray(stream.timestamps, float), fields)
    return out


@dataclass(frozen=True, eq=False)
class Feed:
    """What a tracker is fed: ``n`` deliveries in arrival order.

    Attributes:
        names: the streams, in :data:`INPUT_STREAMS` order.
        stream: ``(n,)`` index into ``names`` of each delivery.
        row: ``(n,)`` the sample delivered (index into its stream's ``fields``; a duplicate repeats one).
        timestamps: ``(n,)`` s, the time the delivery carries (a faulty clock's).
        true_s: ``(n,)`` s, the sample's true time.
        arrival_s: ``(n,)`` s, when it is delivered.
        fields: ``{stream: {field: (rows, ...)}}`` the values as delivered (value faults applied).
        faults: the faults applied.
    """

    names: tuple[str, ...]
    stream: np.ndarray
    row: np.ndarray
    timestamps: np.ndarray
    true_s: np.ndarray
    arrival_s: np.ndarray
    fields: Mapping[str, Mapping[str, np.ndarray]]
    faults: tuple[Fault, ...] = ()

    def __len__(self) -> int:
        return len(self.stream)

    @classmethod
    def from_streams(
        cls,
        streams: Mapping[str, StreamSamples],
        faults: Sequence[Fault] = (),
        seed: int = 0,
        latency_s: float = 0.0,
        imu_packet: int = 1,
    ) -> Feed:
        """Apply ``faults`` to ``streams`` and order every delivery by its arrival.

        ``latency_s``: each sample arrives up to this long after its time (seeded jitter, each stream
        still in order); ``imu_packet``: IMU samples arrive in packets of this many (with the last one).
        """
        faults = tuple(faults)
        for f in faults:
            if not any(s in streams for s in f.streams):
                raise FaultError(f"fault {f}: the session has no {f.stream} stream")
        names = tuple(s for s in INPUT_STREAMS if s in streams)
        parts, fields = [], {}
        for k, name in enumerate(names):
            rng = np.random.default_rng([seed, k])
            mine = [(i, f) for i, f in enumerate(faults) if name in f.streams]
            values, deliveries = _deliveries(
                streams[name], mine, rng, seed, latency_s, imu_packet if name.startswith("imu/") else 1
            )
            fields[name] = MappingProxyType(values)
            parts.append((np.full(len(deliveries[0]), k), *deliveries))
        stream, row, stamp, true, arrival = (np.concatenate([p[i] for p in parts]) for i in range(5))
        order = np.lexsort((np.arange(len(stream)), stream, arrival))
        return cls(names, stream[order], row[order], stamp[order], true[order], arrival[order], MappingProxyType(fields), faults)

    def push(self, tracker, depth_pose=None, stop_s: float = math.inf) -> tuple[list, np.ndarray]:
        """Push every delivery (arriving before ``stop_s``) into ``tracker`` (``push_glove``, ``push_imu``,
        ``push_depth``), a run of one IMU's deliveries as one packet.

        ``depth_pose(joints, confidence, hand_found)`` makes the tracker's depth pose when the depth stream
        holds poses (e.g. :class:`~handfusion.sensors.depth.pose.DepthPose`).  Returns the poses of
        the ticks completed and ``(len(poses),)`` the arrival time (s) of the delivery that completed each.
        """
        poses, emitted = [], []
        names, stream, row, stamps = self.names, self.stream.tolist(), self.row.tolist(), self.timestamps
        n = int(np.searchsorted(self.arrival_s, stop_s, side="left"))
        i = 0
        while i < n:
            name, j = names[stream[i]], i + 1
            values = self.fields[name]
            if name.startswith("imu/"):
                while j < n and stream[j] == stream[i]:
                    j += 1
                rows = self.row[i:j]
                out = tracker.push_imu(name[4:], stamps[i:j], values["gyro"][rows], values["accel"][rows], values["mag"][rows])
            elif name == "glove":
                out = tracker.push_glove(float(stamps[i]), values["readings"][row[i]])
            elif "joints" in values:
                r = row[i]
                out = tracker.push_depth(
                    float(stamps[i]), pose=depth_pose(values["joints"][r], values["confidence"][r], bool(values["hand_found"][r]))
                )
            else:
                out = tracker.push_depth(float(stamps[i]), values["depth"][row[i]])
            poses += out
            emitted += [float(self.arrival_s[j - 1])] * len(out)
            i = j
        return poses, np.array(emitted, float)

    def out_of_order(self) -> int:
        """Deliveries whose timestamp is not after every earlier delivery's of the same stream."""
        count = 0
        for k in range(len(self.names)):
            t = self.timestamps[self.stream == k]
            before = np.maximum.accumulate(np.concatenate([[-math.inf], t]))[:-1]
            count += int((t <= before).sum())
        return count


def _deliveries(samples: StreamSamples, faults, rng, seed: int, latency_s: float, packet: int):
    """One stream's faulted values and its deliveries ``(row, timestamp, true time, arrival)``."""
    true = np.asarray(samples.timestamps, float)
    n = len(true)
    arrival = np.maximum.accumulate(true + rng.uniform(0.0, latency_s, n)) if latency_s > 0 else true.copy()
    if packet > 1:  # a packet goes out with its last sample
        last = np.minimum((np.arange(n) // packet + 1) * packet, n) - 1
        arrival = arrival[last]
    values = {k: np.array(v, copy=True) for k, v in samples.fields.items()}
    keep = np.ones(n, bool)
    stamp = true.copy()
    for index, fault in faults:
        frng = np.random.default_rng([seed, 1000 + index, INPUT_STREAMS.index(samples.name)])
        hit = fault.window(true)
        p = fault.params
        if fault.kind == "dropout":
            keep &= ~hit
        elif fault.kind == "stall":
            rows = np.flatnonzero(hit)
            if len(rows):
                source = max(rows[0] - 1, 0)
                for v in values.values():
                    v[rows] = v[source]
        elif fault.kind == "nan":
            rows = np.flatnonzero(hit & (frng.random(n) < p["fraction"]))
            for v in values.values():
                if v.dtype.kind == "f":
                    v[rows] = np.nan
                elif v.dtype.kind in "iu":
                    v[rows] = 0
        elif fault.kind == "garbage":
            rows = np.flatnonzero(hit & (frng.random(n) < p["fraction"]))
            for name, v in values.items():
                if v.dtype.kind in "fiu":
                    v[rows] = _garbage(name, v.dtype, (len(rows),) + v.shape[1:], p, frng)
        elif fault.kind in ("clock_jump", "clock_backwards"):
            stamp[hit] += p["offset_s"] if fault.kind == "clock_jump" else -p["offset_s"]
        elif fault.kind == "late":
            arrival[hit & (frng.random(n) < p["fraction"])] += p["delay_s"]
    rows = np.flatnonzero(keep)
    row, stamp, true_out, arrival = rows, stamp[rows], true[rows], arrival[rows]
    for index, fault in faults:
        if fault.kind == "duplicate":
            frng = np.random.default_rng([seed, 2000 + index, INPUT_STREAMS.index(samples.name)])
            twice = fault.window(true_out) & (frng.random(len(row)) < fault.params["fraction"])
            row, stamp, true_out = (np.concatenate([a, a[twice]]) for a in (row, stamp, true_out))
            arrival = np.concatenate([arrival, arrival[twice] + fault.params["delay_s"]])
    return values, (row, stamp, true_out, arrival)


def _garbage(name: str, dtype: np.dtype, shape: tuple, params, rng) -> np.ndarray:
    """Garbage values of field ``name`` (see :class:`Fault`)."""
    mode = params["mode"]
    if mode == "bits":
        if dtype.kind == "f":
            with np.errstate(invalid="ignore"):  # signalling NaNs among the patterns
                return rng.integers(0, 2**32, shape, dtype=np.uint32).view(np.float32).astype(dtype)
        info = np.iinfo(dtype)
        return rng.integers(info.min, info.max, shape, endpoint=True).astype(dtype)
    low, high = FULL_SCALE.get(name, (-1e3, 1e3))
    low = low if params["low"] is None else float(params["low"])
    high = high if params["high"] is None else float(params["high"])
    if mode == "saturated":
        value = np.full(shape, high) if low >= 0 else np.where(rng.random(shape) < 0.5, low, high)
    else:
        value = rng.uniform(low, high, shape)
    return value.astype(dtype)
