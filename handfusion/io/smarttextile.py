"""Reader for smart-textile glove recordings (Tashakori et al., Nature Machine Intelligence 2024).

One CSV per recording, ``subjectK/randomN_{l,r}.csv``: ``Time`` (ISO 8601 with a UTC offset),
``Sensor1..25`` (helical stretch-sensor yarns), ``IMU1..4``, 21 joint channels
(``{Pinky,Ring,Middle,Index}{MCPY,MCPZ,PIPZ,DIPZ}``, ``Thumbs{CMCY,CMCZ,MCPY,MCPZ,IPZ}``) and the
hand quaternion ``HandX, HandY, HandZ, HandW``; about 18 Hz.  The joint channels' unit is not
documented: they are angle-like targets, reported in their own unit.  Empty cells become NaN.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from .joint_files import InputError

N_SENSORS = 25
SENSOR_COLUMNS = tuple(f"Sensor{i}" for i in range(1, N_SENSORS + 1))
IMU_COLUMNS = tuple(f"IMU{i}" for i in range(1, 5))
JOINT_COLUMNS = tuple(
    [f"{f}{j}" for f in ("Pinky", "Ring", "Middle", "Index") for j in ("MCPY", "MCPZ", "PIPZ", "DIPZ")]
    + [f"Thumbs{j}" for j in ("CMCY", "CMCZ", "MCPY", "MCPZ", "IPZ")]
)
QUATERNION_COLUMNS = ("HandX", "HandY", "HandZ", "HandW")
_FILE = re.compile(r"^random(\d+)_([lr])\.csv$")


@dataclass(frozen=True)
class TextileRecording:
    """One recording: ``time_s (n,)`` from its first row, ``sensors (n, 25)``, ``imu (n, 4)``,
    ``joints (n, 21)`` (:data:`JOINT_COLUMNS` order, the dataset's unit) and
    ``hand_quaternion_xyzw (n, 4)``; NaN where a cell was empty."""

    path: Path
    subject: str
    hand: str  # "right" | "left"
    index: int  # the N of randomN
    time_s: np.ndarray
    sensors: np.ndarray
    imu: np.ndarray
    joints: np.ndarray
    hand_quaternion_xyzw: np.ndarray

    def complete_rows(self) -> np.ndarray:
        """``(n,)`` bool: rows whose sensors and joint labels are all present."""
        return np.all(np.isfinite(self.sensors), axis=1) & np.all(np.isfinite(self.joints), axis=1)


def _number(cell: str) -> float:
    cell = cell.strip()
    return float(cell) if cell else np.nan


def load_recording(path) -> TextileRecording:
    """Read one ``randomN_{l,r}.csv``; errors name the file, line and column."""
    path = Path(path)
    match = _FILE.match(path.name)
    if match is None:
        raise InputError(f"{path}: expected a file named randomN_l.csv or randomN_r.csv")
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None
    if not rows:
        raise InputError(f"{path}: empty file")
    header = [h.strip() for h in rows[0]]
    needed = ("Time",) + SENSOR_COLUMNS + IMU_COLUMNS + JOINT_COLUMNS + QUATERNION_COLUMNS
    missing = [c for c in needed if c not in header]
    if missing:
        raise InputError(f"{path}: line 1: missing columns {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}")
    col = {name: header.index(name) for name in needed}
    data = [r for r in rows[1:] if any(c.strip() for c in r)]
    if not data:
        raise InputError(f"{path}: no data rows")
    times, values = [], np.full((len(data), len(needed) - 1), np.nan)
    for k, row in enumerate(data):  # parsing text, once per file
        line = k + 2
        if len(row) != len(header):
            raise InputError(f"{path}: line {line}: expected {len(header)} fields, found {len(row)}")
        try:
            times.append(datetime.fromisoformat(row[col["Time"]].strip()).timestamp())
        except ValueError:
            raise InputError(f"{path}: line {line}, column Time: {row[col['Time']]!r} is not an ISO date and time") from None
        for j, name in enumerate(needed[1:]):
            try:
                values[k, j] = _number(row[col[name]])
            except ValueError:
                raise InputError(f"{path}: line {line}, column {name}: {row[col[name]].strip()!r} is not a number") from None
    t = np.array(times)
    if np.any(np.diff(t) < 0):
        line = int(np.flatnonzero(np.diff(t) < 0)[0]) + 3
        raise InputError(f"{path}: line {line}, column Time: time runs backwards")
    s, i, j = len(SENSOR_COLUMNS), len(IMU_COLUMNS), len(JOINT_COLUMNS)
    return TextileRecording(
        path=path,
        subject=path.parent.name,
        hand="left" if match.group(2) == "l" else "right",
        index=int(match.group(1)),
        time_s=t - t[0],
        sensors=values[:, :s],
        imu=values[:, s : s + i],
        joints=values[:, s + i : s + i + j],
        hand_quaternion_xyzw=values[:, s + i + j :],
    )


def load_dataset(data_dir) -> dict[str, dict[str, list[TextileRecording]]]:
    """``{subject: {"right": [recordings by N], "left": [...]}}`` for every ``subject*/randomN_*.csv``."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise InputError(f"{data_dir}: no such directory")
    dataset: dict[str, dict[str, list[TextileRecording]]] = {}
    for path in sorted(data_dir.glob("*/random*_*.csv")):
        rec = load_recording(path)
        dataset.setdefault(rec.subject, {"right": [], "left": []})[rec.hand].append(rec)
    if not dataset:
        raise InputError(f"{data_dir}: no subject folders with randomN_l.csv / randomN_r.csv recordings")
    for hands in dataset.values():
        for recs in hands.values():
            recs.sort(key=lambda r: r.index)
    return dict(sorted(dataset.items()))
