"""The JSON pose message every output stream sends: one fused pose, self-describing, versioned.

One message per output tick (``docs/outputs.md`` shows one in full)::

    {"schema": "handfusion.pose/1", "timestamp_s": 12.35, "sequence": 741, "side": "right",
     "units": {"length": "mm", "angle": "rad", "time": "s"}, "frame": "camera: x right, y down, z forward",
     "joints": {"wrist": [x, y, z], ...},           # the 21 H_D joints, mm
     "joint_confidence": {"wrist": 0.93, ...},     # [0, 1]
     "dofs": {"global_tx": ..., ...},               # the 28 DOFs: global_t* mm, the rest rad
     "dof_confidence": {"global_tx": ..., ...},
     "shares": {"depth": 0.6, "glove": 0.3, "imu": 0.1},
     "depth_confidence": {"wrist": ..., ...}}      # the depth network's own, 0 without depth

A value the tracker does not have (NaN) is ``null``; the text is strict JSON (no NaN literals).
Positions are rounded to 1 µm and angles, confidences and shares to 1e-6, far below what any
modality resolves.
"""

from __future__ import annotations

import json
import math

import numpy as np

from .. import conventions as cv
from ..fusion.poses import MODALITIES, FusedPose

#: Name and version of the message layout; a change to any key or unit increments it.
SCHEMA = "handfusion.pose/1"
UNITS = {"length": "mm", "angle": "rad", "time": "s"}
FRAME = "camera: x right, y down, z forward"
_MM_DECIMALS = 3
_RAD_DECIMALS = 6


def _values(a, decimals: int) -> list:
    """A nested list of ``a`` rounded to ``decimals``, non-finite values as None (JSON null)."""
    a = np.round(np.asarray(a, float), decimals)
    if np.isfinite(a).all():  # the usual case, and much faster than the object array below
        return a.tolist()
    return np.where(np.isfinite(a), a, None).tolist()


def _named(names, values) -> dict:
    return dict(zip(names, values, strict=True))


def pose_message(pose: FusedPose, side: str, sequence: int | None = None) -> dict:
    """The JSON-ready dict of one fused pose (:data:`SCHEMA`) of the ``side`` hand.

    ``sequence``: a running tick number, so a receiver over UDP can tell what it missed.
    """
    cv.check_side(side)
    if not math.isfinite(pose.timestamp):
        raise ValueError(f"pose timestamp must be finite, got {pose.timestamp}")
    dofs = np.asarray(pose.dofs, float)[: cv.N_DOF]
    # Translations are mm, everything else rad; each is rounded at its own resolution.
    dofs = np.where(np.arange(cv.N_DOF) < 3, np.round(dofs, _MM_DECIMALS), dofs)
    message = {
        "schema": SCHEMA,
        "timestamp_s": float(pose.timestamp),
        "side": side,
        "units": dict(UNITS),
        "frame": FRAME,
        "joints": _named(cv.HD_JOINTS, _values(pose.joints, _MM_DECIMALS)),
        "joint_confidence": _named(cv.HD_JOINTS, _values(pose.joint_confidence, _RAD_DECIMALS)),
        "dofs": _named(cv.DOF_NAMES[: cv.N_DOF], _values(dofs, _RAD_DECIMALS)),
        "dof_confidence": _named(cv.DOF_NAMES[: cv.N_DOF], _values(np.asarray(pose.dof_confidence)[: cv.N_DOF], _RAD_DECIMALS)),
        "shares": _named(MODALITIES, _values(pose.shares, _RAD_DECIMALS)),
        "depth_confidence": _named(cv.HD_JOINTS, _values(pose.depth_confidence, _RAD_DECIMALS)),
    }
    if sequence is not None:
        message["sequence"] = int(sequence)
    return message


def pose_json(pose: FusedPose, side: str, sequence: int | None = None) -> str:
    """:func:`pose_message` as compact strict JSON text."""
    return json.dumps(pose_message(pose, side, sequence), separators=(",", ":"), allow_nan=False)


def _number(value, key: str, name: str) -> float:
    if value is None:
        return np.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"pose message: {key}.{name} must be a number or null, got {value!r}")
    return float(value)


def _array(message: dict, key: str, names, width: int | None = None) -> np.ndarray:
    """``(len(names),)`` or ``(len(names), width)`` floats of the object ``message[key]``."""
    block = message.get(key)
    if not isinstance(block, dict):
        raise ValueError(f"pose message: {key!r} must be an object keyed by name, got {type(block).__name__}")
    out = np.empty((len(names),) if width is None else (len(names), width))
    for i, name in enumerate(names):  # a few dozen names per message: decoding, not a hot path
        if name not in block:
            raise ValueError(f"pose message: {key!r} lacks {name!r}")
        value = block[name]
        if width is None:
            out[i] = _number(value, key, name)
        elif isinstance(value, list) and len(value) == width:
            out[i] = [_number(v, key, name) for v in value]
        else:
            raise ValueError(f"pose message: {key}.{name} must be a list of {width} numbers, got {value!r}")
    return out


def pose_from_message(message) -> tuple[FusedPose, str]:
    """``(FusedPose, side)`` back from a pose message (dict or JSON text); null becomes NaN.

    Raises ``ValueError`` naming the key that is missing or malformed, or a schema it does not read.
    """
    if isinstance(message, (str, bytes)):
        try:
            message = json.loads(message)
        except json.JSONDecodeError as exc:
            raise ValueError(f"pose message is not JSON: {exc}") from None
    if not isinstance(message, dict):
        raise ValueError(f"pose message must be a JSON object, got {type(message).__name__}")
    if message.get("schema") != SCHEMA:
        raise ValueError(f"pose message schema {message.get('schema')!r} is not {SCHEMA!r}")
    try:
        side = cv.check_side(message.get("side"))
        timestamp = float(message["timestamp_s"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"pose message: bad 'side' or 'timestamp_s' ({exc})") from None
    dof_names = cv.DOF_NAMES[: cv.N_DOF]
    pose = FusedPose(
        timestamp=timestamp,
        dofs=_array(message, "dofs", dof_names),
        joints=_array(message, "joints", cv.HD_JOINTS, 3),
        dof_confidence=_array(message, "dof_confidence", dof_names),
        joint_confidence=_array(message, "joint_confidence", cv.HD_JOINTS),
        shares=_array(message, "shares", MODALITIES),
        depth_confidence=_array(message, "depth_confidence", cv.HD_JOINTS),
    )
    return pose, side
