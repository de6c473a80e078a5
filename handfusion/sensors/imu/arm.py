"""The arm chain from the IMUs alone: upper arm -> forearm -> hand, in the camera frame.

With a calibration (:mod:`.calibration`), each IMU's sensor-to-earth rotation becomes its
segment's frame in the camera, ``G_i B_i(t) M_i^T``; the wrist is
``shoulder + L1 y_upper + L2 y_forearm`` and the elbow ``shoulder + L1 y_upper``, the shoulder moving
with the arm's posture where the calibration found the trunk moving
(:meth:`~.calibration.ArmCalibration.shoulder_at`).  That is what the
tracker uses when the camera cannot see the hand.

Optionally anchored: the mean wrist offset and hand-rotation offset between the depth labels
and this chain over the last ``anchor_s`` seconds of confident labels before each time are added,
which follows a shoulder that moved (the torso) and slow filter drift.  The synthetic sessions'
shoulder is fixed, so there the anchor only adds the labels' noise; see the benchmark.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ...hand.rotations import nearest_rotation
from ._geometry import describe_runs, transpose
from .ahrs import OrientationTrack
from .calibration import ArmCalibration, DepthLabels


@dataclass(frozen=True, eq=False)
class ArmEstimate:
    """The arm over time, camera frame.

    Attributes:
        timestamps: ``(n,)`` s.
        hand_rotation, forearm_rotation, upper_arm_rotation: ``(n, 3, 3)`` segment frames.
        wrist_mm, elbow_mm: ``(n, 3)``.
        hand_confidence: ``(n,)`` from the hand IMU.  forearm_confidence, upper_arm_confidence: likewise.
        wrist_confidence: ``(n,)`` the lower of the upper-arm and forearm IMUs'.
        issues: each IMU problem, naming the IMU and the time spans affected.

    Where a confidence is 0 the values are finite but meaningless (held or nominal).
    """

    timestamps: np.ndarray
    hand_rotation: np.ndarray
    forearm_rotation: np.ndarray
    upper_arm_rotation: np.ndarray
    wrist_mm: np.ndarray
    elbow_mm: np.ndarray
    hand_confidence: np.ndarray
    forearm_confidence: np.ndarray
    upper_arm_confidence: np.ndarray
    wrist_confidence: np.ndarray
    issues: tuple[str, ...] = ()


def _segment(tracks: Mapping, segment: str, calibration: ArmCalibration, t: np.ndarray):
    track = tracks.get(segment)
    if track is None:
        track = OrientationTrack.missing(segment, "no track given")
    rot, conf = track.at(t)
    return calibration.segment_rotations(segment, rot), conf, track


def _window_mean(times: np.ndarray, values: np.ndarray, query: np.ndarray, window_s: float):
    """Mean of ``values (m, ...)`` at sorted ``times (m,)`` over the ``window_s`` before the last time
    <= each query; ``(n, ...)`` means and ``(n,)`` bool (any value)."""
    last = np.searchsorted(times, query, side="right") - 1
    have = last >= 0
    last_c = np.clip(last, 0, max(len(times) - 1, 0))
    if len(times) == 0:
        return np.zeros((len(query),) + values.shape[1:]), have
    first = np.searchsorted(times, times[last_c] - window_s, side="left")
    csum = np.concatenate([np.zeros((1,) + values.shape[1:]), np.cumsum(values, axis=0)], axis=0)
    count = (last_c + 1 - first).reshape((-1,) + (1,) * (values.ndim - 1))
    return (csum[last_c + 1] - csum[first]) / np.maximum(count, 1), have


def estimate_arm(
    tracks: Mapping, calibration: ArmCalibration, timestamps, anchor: DepthLabels | None = None, anchor_s: float = 1.0
) -> ArmEstimate:
    """Dead-reckon the arm from the IMUs at ``timestamps (n,)`` s.

    Args:
        tracks: ``{segment: OrientationTrack}`` for ``hand``, ``forearm``, ``upper_arm``; a
            missing one gives confidence 0 for what needs it.
        calibration: :class:`~.calibration.ArmCalibration` (or ``ArmCalibration.nominal``).
        timestamps: when to estimate.
        anchor: depth labels to anchor to (their confident frames), or None.
        anchor_s: seconds of confident labels averaged for the anchor.
    """
    t = np.atleast_1d(np.asarray(timestamps, float))
    chain = _chain(tracks, calibration, t)
    hand, wrist, elbow = chain["hand"], chain["wrist"], chain["elbow"]
    if anchor is not None:
        labels = anchor.confident()
        if len(labels):
            at = _chain(tracks, calibration, labels.timestamps)
            ok_h = at["c_h"] > 0
            d = labels.hand_rotation[ok_h] @ transpose(at["hand"][ok_h])  # label = D @ chain
            mean_d, have_d = _window_mean(labels.timestamps[ok_h], d, t, anchor_s)
            hand = np.where(have_d[:, None, None], nearest_rotation(mean_d) @ hand, hand)
            ok_w = at["c_w"] > 0
            offset, have_w = _window_mean(labels.timestamps[ok_w], labels.wrist_mm[ok_w] - at["wrist"][ok_w], t, anchor_s)
            wrist = np.where(have_w[:, None], wrist + offset, wrist)
            elbow = np.where(have_w[:, None], elbow + offset, elbow)

    tr_h, tr_f, tr_u = chain["tracks"]
    issues = list(dict.fromkeys(calibration.issues + tr_h.issues + tr_f.issues + tr_u.issues))
    for track, conf, needs in (
        (tr_h, chain["c_h"], "hand orientation"),
        (tr_f, chain["c_f"], "wrist position"),
        (tr_u, chain["c_u"], "wrist and elbow positions"),
    ):
        issues += _outages(track, t, conf, needs)
    return ArmEstimate(
        t,
        hand,
        chain["fore"],
        chain["upper"],
        wrist,
        elbow,
        chain["c_h"],
        chain["c_f"],
        chain["c_u"],
        chain["c_w"],
        tuple(issues),
    )


def _chain(tracks: Mapping, calibration: ArmCalibration, t: np.ndarray) -> dict:
    """The un-anchored chain at ``t``: segment frames, wrist and elbow, confidences and the tracks used."""
    hand, c_h, tr_h = _segment(tracks, "hand", calibration, t)
    fore, c_f, tr_f = _segment(tracks, "forearm", calibration, t)
    upper, c_u, tr_u = _segment(tracks, "upper_arm", calibration, t)
    shoulder = calibration.shoulder_at(upper[:, :, 1], fore[:, :, 1])  # moves with the posture (a swaying trunk)
    elbow = shoulder + calibration.upper_arm_mm * upper[:, :, 1]
    wrist = elbow + calibration.forearm_mm * fore[:, :, 1]
    return {
        "hand": hand,
        "fore": fore,
        "upper": upper,
        "wrist": wrist,
        "elbow": elbow,
        "c_h": c_h,
        "c_f": c_f,
        "c_u": c_u,
        "c_w": np.minimum(c_f, c_u),
        "tracks": (tr_h, tr_f, tr_u),
    }


def _outages(track: OrientationTrack, t: np.ndarray, conf: np.ndarray, needs: str) -> list[str]:
    """Messages for the requested times ``t`` where ``track`` gives nothing."""
    out = []
    if len(t) == 0 or not (conf <= 0).any():
        return out
    if len(track) == 0:
        return [f"{track.name} IMU: no data at all; {needs} confidence 0 throughout"]
    end = track.timestamps[-1]
    if t[-1] > end + track.max_gap_s:
        out.append(
            f"{track.name} IMU: stream ends at {end:.2f} s, {t[-1] - end:.2f} s before the last requested "
            f"time; {needs} confidence 0 from there"
        )
    inside = (conf <= 0) & (t <= end + track.max_gap_s)
    if inside.any():
        out.append(f"{track.name} IMU: no usable orientation at {describe_runs(t, inside)}; {needs} confidence 0 there")
    return out
