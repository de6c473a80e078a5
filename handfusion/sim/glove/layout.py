"""The glove's sensor layout: :class:`Sensor` (where one stretch sensor sits, its size and the
joints it spans) and :class:`SensorLayout` (all of them, with the reference 44-sensor glove as
:meth:`SensorLayout.default`).

It owns the geometry the rest of the simulator reads: each sensor's surface, position, electrode
length and width, and its weight over each articulation DOF's joint.  The physics of a sensor is
``response``'s; where a given wearing moves it is ``wear``'s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from ... import conventions as cv
from ...hand.model import default_hand
from ...values import frozen_array

#: Sensors of the reference glove.
N_SENSORS = 44

#: Where a sensor can sit.
SURFACES: tuple[str, ...] = ("dorsal", "palmar", "lateral")

_N_ART = len(cv.ARTICULATION)
_ART_INDEX = {name: i for i, name in enumerate(cv.ARTICULATION_NAMES)}

#: ``(20,)`` how far along its digit each DOF's joint lies: 0 base (CMC/MCP), 1 second, 2 third.
DOF_LEVEL = np.array(
    [
        2.0 if ("_dip_" in n or "thumb_ip" in n) else 1.0 if ("_pip_" in n or "thumb_mcp" in n) else 0.0
        for n in cv.ARTICULATION_NAMES
    ]
)


@dataclass(frozen=True)
class Sensor:
    """One stretch sensor of a glove.

    Attributes:
        name: unique within a layout.
        region: the part of the hand: a digit (``"index"``...), ``"abduction"`` or ``"back"``.
        surface: ``"dorsal"``, ``"palmar"`` or ``"lateral"``.
        description: where it sits, in words.
        position_mm: ``(x, y)`` of its centre on a reference right hand at rest, hand frame (mm);
            it decides which sensors are neighbours (cross-talk).
        length_mm, width_mm: electrode size (mm); the strain is stretch / length, ``C0`` ~ area.
        weights: ``((dof_name, weight), ...)`` over :data:`~handfusion.conventions.ARTICULATION_NAMES`
            (a mapping is accepted): how much of each joint's skin stretch the sensor picks up.
    """

    name: str
    region: str
    surface: str
    description: str
    position_mm: tuple[float, float]
    length_mm: float
    width_mm: float
    weights: tuple[tuple[str, float], ...]

    def __post_init__(self):
        where = f"sensor {self.name!r}"
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"sensor name must be a non-empty string, got {self.name!r}")
        for attr in ("region", "description"):
            if not isinstance(getattr(self, attr), str) or not getattr(self, attr):
                raise ValueError(f"{where}: {attr} must be a non-empty string, got {getattr(self, attr)!r}")
        if self.surface not in SURFACES:
            raise ValueError(f"{where}: surface must be one of {SURFACES}, got {self.surface!r}")
        pos = tuple(float(v) for v in np.ravel(self.position_mm))
        if len(pos) != 2 or not all(math.isfinite(v) for v in pos):
            raise ValueError(f"{where}: position_mm must be 2 finite numbers (x, y mm), got {self.position_mm!r}")
        object.__setattr__(self, "position_mm", pos)
        for attr in ("length_mm", "width_mm"):
            v = float(getattr(self, attr))
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{where}: {attr} must be a positive number of mm, got {getattr(self, attr)!r}")
            object.__setattr__(self, attr, v)
        items = self.weights.items() if isinstance(self.weights, Mapping) else self.weights
        weights: dict[str, float] = {}
        for item in items:
            if len(item) != 2:
                raise ValueError(f"{where}: weights must be (dof_name, weight) pairs, got {item!r}")
            dof, w = item
            if dof not in _ART_INDEX:
                raise ValueError(
                    f"{where}: weight on {dof!r}, which is not an articulation DOF (expected one of {cv.ARTICULATION_NAMES})"
                )
            if dof in weights:
                raise ValueError(f"{where}: DOF {dof!r} weighted twice")
            w = float(w)
            if not math.isfinite(w):
                raise ValueError(f"{where}: weight on {dof!r} must be finite, got {w!r}")
            if w != 0.0:
                weights[dof] = w
        if not weights:
            raise ValueError(f"{where}: needs at least one non-zero weight")
        object.__setattr__(self, "weights", tuple(sorted(weights.items(), key=lambda kv: _ART_INDEX[kv[0]])))

    @property
    def weight_vector(self) -> np.ndarray:
        """``(20,)`` weights in :data:`~handfusion.conventions.ARTICULATION` order."""
        w = np.zeros(_N_ART)
        for dof, v in self.weights:
            w[_ART_INDEX[dof]] = v
        return w

    def to_dict(self) -> dict:
        """JSON-able description (weights by DOF name, zeros left out)."""
        return {
            "name": self.name,
            "region": self.region,
            "surface": self.surface,
            "description": self.description,
            "position_mm": list(self.position_mm),
            "length_mm": self.length_mm,
            "width_mm": self.width_mm,
            "weights": dict(self.weights),
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> Sensor:
        """Inverse of :meth:`to_dict`; raises ``ValueError`` on missing or unknown keys."""
        keys = {"name", "region", "surface", "description", "position_mm", "length_mm", "width_mm", "weights"}
        if not isinstance(d, Mapping):
            raise ValueError(f"a sensor must be a mapping, got {type(d).__name__}")
        missing, unknown = keys - set(d), set(d) - keys
        if missing or unknown:
            raise ValueError(f"sensor {d.get('name', '?')!r}: missing keys {sorted(missing)}, unknown keys {sorted(unknown)}")
        return cls(**{k: d[k] for k in keys})


@dataclass(frozen=True)
class SensorLayout:
    """A glove's stretch sensors, in reading order.

    Derived arrays: :attr:`weights` ``(S, 20)``, :attr:`positions` ``(S, 2)`` mm,
    :attr:`lengths` / :attr:`widths` ``(S,)`` mm.
    """

    sensors: tuple[Sensor, ...]

    def __post_init__(self):
        sensors = tuple(self.sensors)
        if not sensors:
            raise ValueError("a sensor layout needs at least one sensor")
        for s in sensors:
            if not isinstance(s, Sensor):
                raise ValueError(f"layout entries must be Sensor, got {type(s).__name__}")
        names = [s.name for s in sensors]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"sensor names must be unique; repeated: {dup}")
        object.__setattr__(self, "sensors", sensors)

    def __len__(self) -> int:
        return len(self.sensors)

    @cached_property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sensors)

    @cached_property
    def index(self) -> Mapping[str, int]:
        return {n: i for i, n in enumerate(self.names)}

    @cached_property
    def weights(self) -> np.ndarray:
        """``(S, 20)`` weights over the articulation DOFs."""
        return frozen_array([s.weight_vector for s in self.sensors])

    @cached_property
    def positions(self) -> np.ndarray:
        """``(S, 2)`` mm, sensor centres on the reference right hand."""
        return frozen_array([s.position_mm for s in self.sensors])

    @cached_property
    def lengths(self) -> np.ndarray:
        return frozen_array([s.length_mm for s in self.sensors])

    @cached_property
    def widths(self) -> np.ndarray:
        return frozen_array([s.width_mm for s in self.sensors])

    @cached_property
    def level_offsets(self) -> np.ndarray:
        """``(S, 20)`` each DOF's joint level minus the sensor's mean level (0 off the sensor).

        Positive: the joint lies distal of the sensor's centre, so a distal shift favours it.
        """
        a = np.abs(self.weights)
        mean = (a * DOF_LEVEL).sum(1, keepdims=True) / a.sum(1, keepdims=True)
        return frozen_array(np.where(a > 0, DOF_LEVEL - mean, 0.0))

    def to_dict(self) -> dict:
        """JSON-able description for recording metadata."""
        return {"format": "handfusion.glove_layout", "version": 1, "sensors": [s.to_dict() for s in self.sensors]}

    @classmethod
    def from_dict(cls, d: Mapping) -> SensorLayout:
        """Inverse of :meth:`to_dict`; raises ``ValueError`` with the reason on bad input."""
        if not isinstance(d, Mapping) or "sensors" not in d:
            raise ValueError("a glove layout must be a mapping with a 'sensors' list")
        if d.get("format", "handfusion.glove_layout") != "handfusion.glove_layout" or d.get("version", 1) != 1:
            raise ValueError(f"unsupported glove layout format {d.get('format')!r} version {d.get('version')!r}")
        return cls(tuple(Sensor.from_dict(s) for s in d["sensors"]))

    @classmethod
    def default(cls) -> SensorLayout:
        """The 44-sensor layout of the reference glove.

        * 20 finger sensors, per finger (index, middle, ring, pinky), dorsal: ``{f}_mcp``,
          ``{f}_pip``, ``{f}_dip`` over one joint each; ``{f}_mcp_pip`` and ``{f}_pip_dip``
          spanning two joints (beside the single-joint ones).
        * 4 abduction sensors: ``abd_index_middle``, ``abd_middle_ring``, ``abd_ring_pinky`` in
          the webs between the knuckles (the difference of the two abductions, a little MCP
          flexion) and ``web_thumb_index`` over the thumb-index web (CMC abduction mostly).
        * 10 thumb sensors: ``thumb_cmc`` (dorsal over the CMC), ``thumb_cmc_radial`` (radial
          side of the CMC, abduction), ``thumb_metacarpal`` (along the metacarpal: CMC flexion and
          abduction), ``thumb_mcp``, ``thumb_ip``, ``thumb_cmc_mcp`` and ``thumb_mcp_ip`` (spans),
          ``thumb_thenar`` (palmar, the thenar eminence: opposition), ``thumb_index_dorsal``
          (first dorsal interosseous space) and ``thumb_mcp_radial`` (radial side of the MCP).
        * 10 back-of-hand sensors: ``back_{f}`` over each metacarpal (its MCP flexion, a little
          of the neighbours'), ``arch_index_middle``, ``arch_middle_ring``, ``arch_ring_pinky``
          across neighbouring knuckles, ``back_transverse_distal`` and
          ``back_transverse_proximal`` across the back (the palm arch: the sum of the MCP
          flexions) and ``back_ulnar_edge`` (pinky MCP flexion and abduction).
        """
        return _default_layout()


@lru_cache(maxsize=1)
def _default_layout() -> SensorLayout:
    hand = default_hand("right")
    centre = {n: hand.rest_centres[i, :2] for i, n in enumerate(cv.HG_CENTRES)}

    def at(*names, dx=0.0, dy=0.0):
        p = np.mean([centre[n] for n in names], axis=0) + [dx, dy]
        return (round(float(p[0]), 2), round(float(p[1]), 2))

    sensors: list[Sensor] = []

    def add(name, region, surface, description, position, length, width, weights):
        sensors.append(Sensor(name, region, surface, description, position, length, width, weights))

    fingers = cv.FINGERS[1:]
    for f in fingers:
        mcp, pip, dip = f"{f}_mcp_flexion", f"{f}_pip_flexion", f"{f}_dip_flexion"
        add(f"{f}_mcp", f, "dorsal", f"over the {f} MCP", at(f"{f}_base"), 22.0, 8.0, {mcp: 1.0})
        add(f"{f}_pip", f, "dorsal", f"over the {f} PIP", at(f"{f}_bottom"), 18.0, 7.0, {pip: 1.0})
        add(f"{f}_dip", f, "dorsal", f"over the {f} DIP", at(f"{f}_middle"), 14.0, 6.0, {dip: 1.0})
        add(
            f"{f}_mcp_pip",
            f,
            "dorsal",
            f"along the {f} proximal phalanx, MCP to PIP",
            at(f"{f}_base", f"{f}_bottom", dx=3.0),
            44.0,
            6.0,
            {mcp: 0.85, pip: 0.85},
        )
        add(
            f"{f}_pip_dip",
            f,
            "dorsal",
            f"along the {f} middle phalanx, PIP to DIP",
            at(f"{f}_bottom", f"{f}_middle", dx=3.0),
            30.0,
            6.0,
            {pip: 0.85, dip: 0.85},
        )
    for a, b in zip(fingers[:-1], fingers[1:]):
        add(
            f"abd_{a}_{b}",
            "abduction",
            "dorsal",
            f"in the web between the {a} and {b} knuckles",
            at(f"{a}_base", f"{b}_base", dy=4.0),
            18.0,
            6.0,
            {f"{b}_mcp_abduction": 1.0, f"{a}_mcp_abduction": -1.0, f"{a}_mcp_flexion": 0.1, f"{b}_mcp_flexion": 0.1},
        )
    add(
        "web_thumb_index",
        "abduction",
        "dorsal",
        "over the web between thumb and index",
        at("thumb_bottom", "index_base"),
        30.0,
        8.0,
        {"thumb_cmc_abduction": 1.0, "thumb_cmc_flexion": 0.3, "index_mcp_abduction": 0.3},
    )

    t_abd, t_cmc, t_mcp, t_ip = (f"thumb_{j}" for j in ("cmc_abduction", "cmc_flexion", "mcp_flexion", "ip_flexion"))
    for args in (
        ("thumb_cmc", "dorsal", "dorsal over the thumb CMC", at("thumb_base"), 24.0, 8.0, {t_cmc: 1.0, t_abd: 0.2}),
        (
            "thumb_cmc_radial",
            "lateral",
            "radial side of the thumb CMC",
            at("thumb_base", dx=8.0),
            24.0,
            7.0,
            {t_abd: 0.8, t_cmc: 0.3},
        ),
        (
            "thumb_metacarpal",
            "dorsal",
            "along the thumb metacarpal",
            at("thumb_base", "thumb_bottom"),
            34.0,
            7.0,
            {t_cmc: 0.5, t_abd: 0.5},
        ),
        ("thumb_mcp", "dorsal", "over the thumb MCP", at("thumb_bottom"), 20.0, 8.0, {t_mcp: 1.0}),
        ("thumb_ip", "dorsal", "over the thumb IP", at("thumb_middle"), 16.0, 7.0, {t_ip: 1.0}),
        (
            "thumb_cmc_mcp",
            "dorsal",
            "spanning the thumb CMC and MCP",
            at("thumb_base", "thumb_bottom", dx=4.0),
            44.0,
            6.0,
            {t_cmc: 0.7, t_mcp: 0.85},
        ),
        (
            "thumb_mcp_ip",
            "dorsal",
            "spanning the thumb MCP and IP",
            at("thumb_bottom", "thumb_middle", dx=3.0),
            32.0,
            6.0,
            {t_mcp: 0.85, t_ip: 0.85},
        ),
        (
            "thumb_thenar",
            "palmar",
            "over the thenar eminence (opposition)",
            at("thumb_fold", "palm_thumb"),
            36.0,
            10.0,
            {t_abd: 0.6, t_cmc: 0.6},
        ),
        (
            "thumb_index_dorsal",
            "dorsal",
            "first dorsal interosseous space",
            at("thumb_fold", "palm_index"),
            32.0,
            8.0,
            {t_abd: 0.6, t_cmc: 0.4, "index_mcp_flexion": 0.15},
        ),
        (
            "thumb_mcp_radial",
            "lateral",
            "radial side of the thumb MCP",
            at("thumb_bottom", dx=7.0),
            20.0,
            6.0,
            {t_mcp: 0.6, t_abd: 0.3},
        ),
    ):
        add(args[0], "thumb", *args[1:])

    for i, f in enumerate(fingers):
        w = {f"{f}_mcp_flexion": 0.35}
        for g in fingers[max(i - 1, 0) : i + 2]:
            if g != f:
                w[f"{g}_mcp_flexion"] = 0.1
        add(f"back_{f}", "back", "dorsal", f"over the {f} metacarpal", at(f"palm_{f}", "palm_back", dy=15.0), 40.0, 8.0, w)
    for a, b in zip(fingers[:-1], fingers[1:]):
        add(
            f"arch_{a}_{b}",
            "back",
            "dorsal",
            f"across the {a} and {b} knuckles",
            at(f"palm_{a}", f"palm_{b}"),
            24.0,
            8.0,
            {f"{a}_mcp_flexion": 0.3, f"{b}_mcp_flexion": 0.3, f"{b}_mcp_abduction": 0.2, f"{a}_mcp_abduction": -0.2},
        )
    all_mcp = {f"{f}_mcp_flexion": 0.2 for f in fingers}
    add(
        "back_transverse_distal",
        "back",
        "dorsal",
        "across the back, behind the knuckles (palm arch)",
        at("palm_index", "palm_pinky", dy=-12.0),
        50.0,
        10.0,
        all_mcp,
    )
    add(
        "back_transverse_proximal",
        "back",
        "dorsal",
        "across the back near the wrist (palm arch)",
        at("palm_left", "palm_right", dy=20.0),
        48.0,
        10.0,
        {**{k: 0.12 for k in all_mcp}, t_abd: 0.1},
    )
    add(
        "back_ulnar_edge",
        "back",
        "dorsal",
        "ulnar edge of the hand",
        at("palm_pinky", "palm_right", dx=-8.0),
        36.0,
        8.0,
        {"pinky_mcp_flexion": 0.3, "pinky_mcp_abduction": 0.4},
    )
    layout = SensorLayout(tuple(sensors))
    assert len(layout) == N_SENSORS, len(layout)
    return layout
