"""Self-calibration of the three IMUs and the arm from confident depth frames (least squares).

What the depth camera observes in a confident frame ``j``: the hand frame ``A_j`` (camera frame)
and the wrist ``w_j`` (mm).  What each IMU's filter gives: its sensor-to-earth rotation ``B_j``
(NWU, :mod:`.frames`).  The unknowns and the constraints that make them observable:

* **Hand IMU mounting ``M_h`` and the earth-to-camera rotation ``C``** (heading offset plus any
  camera tilt): ``A_j M_h = C B_j``, a hand-eye problem; alternating Wahba (Kabsch) solutions for
  ``C`` and ``M_h``, Huber-weighted, from the nominal mounting.  Needs the hand to turn about
  two or more axes; ``C`` is common to all IMUs.
* **Arm lengths ``L1, L2``, shoulder ``s`` and the arm IMUs' long axes**: the depth camera never
  sees the upper arm or the forearm, but the chain does: ``w_j = s + L1 y_u,j + L2 y_f,j`` with the
  segments' long axes ``y = G B_j u`` (``u`` the axis in the sensor frame).  With ``a = L1 u_u`` and
  ``b = L2 u_f`` this is *linear* in ``(s, a, b)``: one least-squares solve gives the start.
* **Per-IMU corrections ``G = E C``**: each filter has its own constant tilt / heading error from
  its accelerometer and gyro offsets (2-7 deg in the simulator), so ``C`` from the hand IMU does not
  fit the other two exactly.  A small left rotation ``E`` per arm IMU (prior sd
  ``imu_offset_sd_deg``) is estimated with everything else in a nonlinear refinement; it is
  told apart from the mounting by the shape of the wrist trajectory as the arm turns.
* **Roll of the arm IMUs about the long axis**: not in the positions.  Two joint constraints fix
  it: the wrist has no twist, so the forearm's Z is perpendicular to the hand's flexion axis
  (``(A_j R_rest e_x) . (F_j e_z) = 0``), and the elbow is a hinge, so the forearm's long axis is
  perpendicular to the upper arm's X (``(U_j e_x) . (F_j e_y) = 0``).

* **Trunk motion**: a user who sways or leans moves the shoulder, and a still-shoulder fit takes that
  motion for arm length (``docs/fusion.md``, "The shoulder").  A second fit lets
  the shoulder follow the arm's posture, ``s(t) = s + K [y_u; y_f]`` (``K (3, 6)`` mm, prior sd
  ``trunk_sd_mm``: a reaching arm leans the trunk), its lengths held to the prior; it is taken only
  where it explains the labels much better (:data:`TRUNK_GAIN_MIN_MM`), so a still shoulder keeps the
  still fit.  ``K`` and the lengths share the posture's isotropic part: with a moving trunk the lengths
  stay within about ``length_sd_mm`` of the prior.

Assumed: the shoulder moves with the arm's posture only (above), the depth labels are
unbiased with the noise given in :class:`ArmPrior`, and the nominal mountings are right to about
``mounting_sd_deg``.  The refinement is ``scipy.optimize.least_squares`` on all of it at once
(17 unknowns; a few thousand residuals).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property
from types import MappingProxyType

import numpy as np
from scipy.optimize import least_squares

from ... import conventions as cv
from ...errors import CalibrationError
from ...hand.model import HandModel
from ...hand.rotations import matrix_from_rotvec, nearest_rotation, rotvec_from_matrix
from ...wearable import SEGMENTS
from . import frames
from ._geometry import rotation_angle

_EX, _EY, _EZ = np.eye(3)
#: The fit with trunk motion (module docstring) is tried where the still-shoulder fit leaves a wrist rms
#: above this many ``wrist_sd_mm`` (the labels' own noise), and taken where it lowers that rms by at least
#: :data:`TRUNK_GAIN_MIN_MM` and to at most :data:`TRUNK_GAIN_MAX_RATIO` of it.
TRUNK_TRY_ABOVE_SD = 2.0
TRUNK_GAIN_MIN_MM = 2.0
TRUNK_GAIN_MAX_RATIO = 0.9
#: The trunk gain's features: the upper arm's and the forearm's long axes (camera frame), 6 numbers.
TRUNK_FEATURES = 6


@dataclass(frozen=True, eq=False)
class DepthLabels:
    """What the depth tracker reports per frame, camera frame.

    Attributes:
        timestamps: ``(n,)`` s.
        hand_rotation: ``(n, 3, 3)`` hand frame (columns X, Y, Z; ``conventions``).
        wrist_mm: ``(n, 3)`` the wrist (H_D joint 0, the hand frame's origin), mm.
        confidence: ``(n,)`` in [0, 1]; frames with 0 are never used.
    """

    timestamps: np.ndarray
    hand_rotation: np.ndarray
    wrist_mm: np.ndarray
    confidence: np.ndarray

    def __post_init__(self):
        t = np.asarray(self.timestamps, float)
        n = len(t)
        shapes = {"timestamps": (n,), "hand_rotation": (n, 3, 3), "wrist_mm": (n, 3), "confidence": (n,)}
        for name, shape in shapes.items():
            value = np.asarray(getattr(self, name), float)
            if value.shape != shape:
                raise ValueError(f"DepthLabels.{name} must be {shape} for {n} frames, got {value.shape}")
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return len(self.timestamps)

    def select(self, mask) -> DepthLabels:
        """The frames where ``mask (n,)`` is True."""
        m = np.asarray(mask, bool)
        return DepthLabels(self.timestamps[m], self.hand_rotation[m], self.wrist_mm[m], self.confidence[m])

    def confident(self) -> DepthLabels:
        """The frames with confidence > 0 and finite values, in time order."""
        ok = (self.confidence > 0) & np.isfinite(self.wrist_mm).all(1) & np.isfinite(self.hand_rotation).all((1, 2))
        ok &= np.isfinite(self.timestamps)
        order = np.flatnonzero(ok)[np.argsort(self.timestamps[ok], kind="stable")]
        return DepthLabels(self.timestamps[order], self.hand_rotation[order], self.wrist_mm[order], self.confidence[order])


@dataclass(frozen=True)
class ArmPrior:
    """What is assumed before calibrating (mm, degrees) and the depth labels' noise.

    Segment lengths: anthropometric means (upper arm 0.186 H, forearm 0.146 H at a stature H of
    1.67 m).  ``trunk_sd_mm``: the prior sd of each entry of the trunk gain ``K`` (mm per unit of a
    segment direction; module docstring).  Shoulder: a seated user whose right shoulder is 18 cm to the camera's left, 20 cm
    below its axis and 79 cm away (mirrored in x for a left arm).
    """

    upper_arm_mm: float = 310.9
    forearm_mm: float = 244.0
    length_sd_mm: float = 40.0
    shoulder_mm: tuple[float, float, float] = (-180.0, 200.0, 790.0)
    shoulder_sd_mm: float = 300.0
    mounting_sd_deg: float = 5.0
    imu_offset_sd_deg: float = 5.0
    wrist_sd_mm: float = 5.0
    hand_sd_deg: float = 3.0
    elbow_hinge_sd_deg: float = 2.0
    trunk_sd_mm: float = 300.0

    @classmethod
    def for_side(cls, side: str, **kwargs) -> ArmPrior:
        """The default prior for a ``"right"`` or ``"left"`` arm (the shoulder mirrored in x)."""
        prior = cls(**kwargs)
        if cv.check_side(side) == "left":
            x, y, z = prior.shoulder_mm
            prior = replace(prior, shoulder_mm=(-x, y, z))
        return prior


def _frozen(mapping) -> MappingProxyType:
    out = {}
    for k, v in mapping.items():
        a = np.array(v, float)
        a.setflags(write=False)
        out[k] = a
    return MappingProxyType(out)


@dataclass(frozen=True, eq=False)
class ArmCalibration:
    """Everything the arm estimator needs (camera frame, mm).

    Attributes:
        earth_to_camera: ``(3, 3)`` common AHRS-earth (NWU) to camera rotation (the hand IMU's).
        imu_corrections: per segment ``(3, 3)`` small left correction ``E``; the IMU's
            earth-to-camera rotation is ``E @ earth_to_camera`` (identity for the hand).
        mountings: per segment ``(3, 3)`` sensor-to-segment rotation.
        upper_arm_mm, forearm_mm: segment lengths.  shoulder_mm: ``(3,)``.
        trunk_gain: ``(3, 6)`` mm: the shoulder at a posture is ``shoulder_mm + trunk_gain @ [y_u; y_f]``
            (the two long axes, camera frame; :meth:`shoulder_at`); zero for a still shoulder.
        calibrated: False for the nominal (uncalibrated) values.
        report: fit diagnostics (frames used, rms residuals).
        issues: what could not be calibrated, and why.
    """

    earth_to_camera: np.ndarray
    imu_corrections: Mapping[str, np.ndarray]
    mountings: Mapping[str, np.ndarray]
    upper_arm_mm: float
    forearm_mm: float
    shoulder_mm: np.ndarray
    calibrated: bool = False
    report: Mapping[str, float] = field(default_factory=dict)
    issues: tuple[str, ...] = ()
    trunk_gain: np.ndarray = field(default_factory=lambda: np.zeros((3, TRUNK_FEATURES)))

    def __post_init__(self):
        object.__setattr__(self, "earth_to_camera", np.array(self.earth_to_camera, float))
        object.__setattr__(self, "shoulder_mm", np.array(self.shoulder_mm, float))
        gain = np.array(self.trunk_gain, float)
        if gain.shape != (3, TRUNK_FEATURES) or not np.isfinite(gain).all():
            raise ValueError(f"ArmCalibration.trunk_gain must be a finite (3, {TRUNK_FEATURES}) array, got shape {gain.shape}")
        object.__setattr__(self, "trunk_gain", gain)
        object.__setattr__(self, "imu_corrections", _frozen(self.imu_corrections))
        object.__setattr__(self, "mountings", _frozen(self.mountings))
        object.__setattr__(self, "report", MappingProxyType(dict(self.report)))
        missing = [s for s in SEGMENTS if s not in self.mountings]
        if missing:
            raise ValueError(f"ArmCalibration needs a mounting for every segment; missing {missing}")

    def __reduce__(self):  # the read-only mappings do not pickle; the constructor freezes them again
        return (
            type(self),
            (
                self.earth_to_camera,
                dict(self.imu_corrections),
                dict(self.mountings),
                self.upper_arm_mm,
                self.forearm_mm,
                self.shoulder_mm,
                self.calibrated,
                dict(self.report),
                self.issues,
                self.trunk_gain,
            ),
        )

    @cached_property
    def moves_shoulder(self) -> bool:
        """Whether the shoulder follows the arm's posture (a non-zero :attr:`trunk_gain`)."""
        return bool(np.any(self.trunk_gain))

    def shoulder_at(self, upper_axis, forearm_axis) -> np.ndarray:
        """``(..., 3)`` mm: the shoulder at the segments' long axes ``upper_axis``, ``forearm_axis`` ``(..., 3)``
        (camera frame, unit)."""
        if not self.moves_shoulder:
            return np.broadcast_to(self.shoulder_mm, np.broadcast_shapes(np.shape(upper_axis), np.shape(forearm_axis)))
        features = np.concatenate([np.asarray(upper_axis, float), np.asarray(forearm_axis, float)], axis=-1)
        return self.shoulder_mm + features @ self.trunk_gain.T

    @classmethod
    def nominal(cls, nominal_mountings: Mapping[str, np.ndarray], prior: ArmPrior = ArmPrior()) -> ArmCalibration:
        """The uncalibrated guess: nominal mountings, the level north-facing camera, the prior's arm."""
        return cls(
            frames.NWU_TO_CAMERA,
            {s: np.eye(3) for s in SEGMENTS},
            nominal_mountings,
            prior.upper_arm_mm,
            prior.forearm_mm,
            prior.shoulder_mm,
        )

    def imu_to_camera(self, segment: str) -> np.ndarray:
        """``(3, 3)`` the AHRS-earth to camera rotation for ``segment``'s IMU."""
        return self.imu_corrections.get(segment, np.eye(3)) @ self.earth_to_camera

    @cached_property
    def _to_camera(self) -> dict:
        """:meth:`imu_to_camera` of every segment, once (the chain reads it three times a tick)."""
        return {s: self.imu_to_camera(s) for s in self.mountings}

    def segment_rotations(self, segment: str, sensor_to_earth) -> np.ndarray:
        """``(n, 3, 3)`` the segment's frame in the camera from its IMU's ``(n, 3, 3)`` sensor-to-earth rotations."""
        return self._to_camera[segment] @ np.asarray(sensor_to_earth, float) @ self.mountings[segment].T

    def to_dict(self) -> dict:
        """JSON-able (rotations as nested lists)."""
        return {
            "earth_to_camera": self.earth_to_camera.tolist(),
            "imu_corrections": {k: v.tolist() for k, v in self.imu_corrections.items()},
            "mountings": {k: v.tolist() for k, v in self.mountings.items()},
            "upper_arm_mm": self.upper_arm_mm,
            "forearm_mm": self.forearm_mm,
            "shoulder_mm": self.shoulder_mm.tolist(),
            "calibrated": self.calibrated,
            "report": dict(self.report),
            "issues": list(self.issues),
            "trunk_gain": self.trunk_gain.tolist(),
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> ArmCalibration:
        return cls(
            d["earth_to_camera"],
            d["imu_corrections"],
            d["mountings"],
            float(d["upper_arm_mm"]),
            float(d["forearm_mm"]),
            d["shoulder_mm"],
            bool(d.get("calibrated", True)),
            d.get("report", {}),
            tuple(d.get("issues", ())),
            d.get("trunk_gain", np.zeros((3, TRUNK_FEATURES))),
        )


def nominal_mountings(metadata: Mapping) -> dict:
    """``{segment: (3, 3)}`` nominal sensor-to-segment rotations from a recording's ``imus.placements``."""
    try:
        placements = metadata["imus"]["placements"]
        return {p["segment"]: matrix_from_rotvec(np.array(p["mounting_rotvec"], float)) for p in placements}
    except (KeyError, TypeError) as exc:
        raise CalibrationError(f"recording metadata has no usable imus.placements ({exc!r})") from None


# --------------------------------------------------------------------------- hand-eye


def calibrate_hand(
    hand_rotation, sensor_to_earth, mounting0, weights=None, iterations: int = 60
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve ``A_j M = C B_j`` for the mounting ``M`` and earth-to-camera ``C`` (alternating Wahba).

    ``hand_rotation (n, 3, 3)`` depth hand frames ``A``, ``sensor_to_earth (n, 3, 3)`` ``B``,
    ``mounting0 (3, 3)`` the start.  Huber weights (threshold 2.5x the median residual) limit
    outlier frames.  Returns ``C``, ``M`` and the ``(n,)`` residual angles (rad).
    """
    a = np.asarray(hand_rotation, float)
    b = np.asarray(sensor_to_earth, float)
    w = np.ones(len(a)) if weights is None else np.asarray(weights, float)
    m = np.asarray(mounting0, float)
    c = nearest_rotation(np.einsum("n,nij,jk,nlk->il", w, a, m, b))
    huber = w
    for it in range(iterations):
        c_prev, m_prev = c, m
        c = nearest_rotation(np.einsum("n,nij,jk,nlk->il", huber, a, m, b))
        m = nearest_rotation(np.einsum("n,nji,jk,nkl->il", huber, a, c, b))
        if it % 5 == 4:
            resid = rotation_angle(a @ m, c @ b)
            scale = 2.5 * max(float(np.median(resid)), 1e-6)
            huber = w * np.minimum(1.0, scale / np.maximum(resid, 1e-12))
        if rotation_angle(c_prev, c) < 1e-9 and rotation_angle(m_prev, m) < 1e-9 and it > 10:
            break
    return c, m, rotation_angle(a @ m, c @ b)


# --------------------------------------------------------------------------- arm chain


def _align_axis(rotation_t: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """``rotation_t (3, 3)`` (a mounting transposed: segment axes in sensor columns) turned the least
    so that its Y column points along unit ``axis``."""
    y = rotation_t[:, 1]
    v = np.cross(y, axis)
    s, c = np.linalg.norm(v), float(np.dot(y, axis))
    turn = np.eye(3) if s < 1e-12 else matrix_from_rotvec(v / s * math.atan2(s, c))
    return turn @ rotation_t


def _linear_arm(wrist, rot_u, rot_f, prior: ArmPrior, mounts_t0) -> np.ndarray:
    """Ridge least squares of ``w = s + R_u a + R_f b`` (camera-frame sensor rotations): ``(9,)`` = s, a, b."""
    n = len(wrist)
    jac = np.concatenate([np.broadcast_to(np.eye(3), (n, 3, 3)), rot_u, rot_f], axis=2).reshape(-1, 9)
    x0 = np.concatenate([prior.shoulder_mm, prior.upper_arm_mm * mounts_t0[0][:, 1], prior.forearm_mm * mounts_t0[1][:, 1]])
    sd = np.array([prior.shoulder_sd_mm] * 3 + [prior.length_sd_mm * 3] * 6)
    precision = (prior.wrist_sd_mm / sd) ** 2
    normal = jac.T @ jac + np.diag(precision)
    return np.linalg.solve(normal, jac.T @ wrist.reshape(-1) + precision * x0)


def calibrate_arm(
    tracks: Mapping,
    labels: DepthLabels,
    nominal: Mapping[str, np.ndarray],
    prior: ArmPrior = ArmPrior(),
    model: HandModel | None = None,
    min_frames: int = 90,
) -> ArmCalibration:
    """Calibrate mountings, the earth-to-camera rotation, arm lengths and shoulder (see the module docstring).

    Args:
        tracks: ``{segment: OrientationTrack}`` (:func:`~.ahrs.track_recording`).
        labels: :class:`DepthLabels`; only confident frames are used.
        nominal: ``{segment: (3, 3)}`` nominal sensor-to-segment mountings (:func:`nominal_mountings`).
        prior: :class:`ArmPrior` (lengths, shoulder, noise levels).
        model: the user's hand model for the wrist's rest rotation (identity rest if None).
        min_frames: fewer usable frames than this raise :class:`CalibrationError` (hand) or leave
            the arm at the prior (named in ``issues``).
    """
    missing = [s for s in SEGMENTS if s not in nominal]
    if missing:
        raise CalibrationError(f"no nominal mounting for {missing}")
    labels = labels.confident()
    issues = []
    hand = tracks.get("hand")
    if hand is None:
        raise CalibrationError("no hand IMU track: the hand IMU ties the IMUs to the camera")
    b_h, c_h = hand.at(labels.timestamps)
    use = c_h > 0
    if use.sum() < min_frames:
        raise CalibrationError(f"only {int(use.sum())} confident depth frames with a working hand IMU (need {min_frames})")
    c, m_h, resid_h = calibrate_hand(labels.hand_rotation[use], b_h[use], nominal["hand"], labels.confidence[use])
    report = {"hand_frames": int(use.sum()), "hand_rms_deg": math.degrees(float(np.sqrt(np.mean(resid_h**2))))}
    calib = dict(
        earth_to_camera=c,
        imu_corrections={s: np.eye(3) for s in SEGMENTS},
        mountings={**nominal, "hand": m_h},
        upper_arm_mm=prior.upper_arm_mm,
        forearm_mm=prior.forearm_mm,
        shoulder_mm=prior.shoulder_mm,
    )

    arm_tracks = [tracks.get(s) for s in ("upper_arm", "forearm")]
    if any(t is None for t in arm_tracks):
        issues.append("arm not calibrated: no upper-arm or forearm IMU track (lengths and shoulder from the prior)")
        return ArmCalibration(**calib, calibrated=True, report=report, issues=tuple(issues))
    (b_u, c_u), (b_f, c_f) = (t.at(labels.timestamps) for t in arm_tracks)
    use_arm = use & (c_u > 0) & (c_f > 0)
    if use_arm.sum() < min_frames:
        names = [t.name for t, cc in zip(arm_tracks, (c_u, c_f)) if (cc[use] > 0).sum() < min_frames]
        issues.append(
            f"arm not calibrated: only {int(use_arm.sum())} confident frames with working upper-arm and forearm IMUs "
            f"(need {min_frames}; short: {', '.join(names) or 'overlap'}); lengths and shoulder from the prior"
        )
        return ArmCalibration(**calib, calibrated=True, report=report, issues=tuple(issues))

    fit = _fit_arm(labels.select(use_arm), c @ b_u[use_arm], c @ b_f[use_arm], nominal, prior, model)
    report.update(fit.pop("report"))
    calib["mountings"] = {**calib["mountings"], **fit.pop("mountings")}
    calib.update(fit)
    return ArmCalibration(**calib, calibrated=True, report=report, issues=tuple(issues))


def _fit_arm(labels: DepthLabels, rot_u, rot_f, nominal, prior: ArmPrior, model: HandModel | None) -> dict:
    """The arm's linear start and nonlinear refinement; ``rot_u``, ``rot_f`` sensor-to-camera under ``C``."""
    wrist, hand = labels.wrist_mm, labels.hand_rotation
    rest_f = np.eye(3) if model is None else model.rest_rotations[cv.FOREARM]
    flex_axis = hand @ rest_f[:, 0]  # (n, 3) the wrist's flexion axis in the camera frame
    nom_t = [nominal["upper_arm"].T, nominal["forearm"].T]
    x = _linear_arm(wrist, rot_u, rot_f, prior, nom_t)
    s0, a, b = x[:3], x[3:6], x[6:]
    lengths0 = np.array([np.linalg.norm(a), np.linalg.norm(b)])
    if not np.all((lengths0 > 50.0) & (lengths0 < 1000.0)):  # a degenerate start (an arm held still): the prior's
        lengths0 = np.array([prior.upper_arm_mm, prior.forearm_mm])
        a, b = lengths0[0] * nom_t[0][:, 1], lengths0[1] * nom_t[1][:, 1]
        s0 = np.asarray(prior.shoulder_mm, float)
    start_t = [_align_axis(nom_t[0], a / lengths0[0]), _align_axis(nom_t[1], b / lengths0[1])]

    sd_w, sd_j, sd_e = prior.wrist_sd_mm, math.radians(prior.hand_sd_deg), math.radians(prior.elbow_hinge_sd_deg)
    sd_off, sd_mount = math.radians(prior.imu_offset_sd_deg), math.radians(prior.mounting_sd_deg)

    n_still = 17  # s, l1, l2, e_u, e_f, the two mounting turns; then the trunk gain's 18 with trunk motion

    def unpack(p):
        s, l1, l2 = p[:3], p[3], p[4]
        e_u, e_f = matrix_from_rotvec(p[5:8]), matrix_from_rotvec(p[8:11])
        mt_u, mt_f = start_t[0] @ matrix_from_rotvec(p[11:14]), start_t[1] @ matrix_from_rotvec(p[14:17])
        gain = p[n_still:].reshape(3, TRUNK_FEATURES) if len(p) > n_still else None
        return s, l1, l2, e_u, e_f, mt_u, mt_f, gain

    def positions(parts):
        """The wrist labels less the chain's wrist ``(n, 3)`` mm, and the segment frames, at ``unpack(p)``."""
        s, l1, l2, e_u, e_f, mt_u, mt_f, gain = parts
        upper = e_u @ rot_u @ mt_u  # (n, 3, 3) segment frames, camera
        fore = e_f @ rot_f @ mt_f
        pos = wrist - s - l1 * upper[:, :, 1] - l2 * fore[:, :, 1]
        if gain is not None:
            pos = pos - np.concatenate([upper[:, :, 1], fore[:, :, 1]], axis=1) @ gain.T
        return pos, upper, fore

    def residuals(p):
        parts = unpack(p)
        s, l1, l2, e_u, e_f, mt_u, mt_f, gain = parts
        pos, upper, fore = positions(parts)
        joint = np.einsum("ni,ni->n", flex_axis, fore[:, :, 2]) / sd_j
        hinge = np.einsum("ni,ni->n", upper[:, :, 0], fore[:, :, 1]) / sd_e
        mount_dev = np.concatenate([rotvec_from_matrix(nom_t[0].T @ mt_u), rotvec_from_matrix(nom_t[1].T @ mt_f)])
        priors = [
            (s - np.asarray(prior.shoulder_mm)) / prior.shoulder_sd_mm,
            (np.array([l1, l2]) - [prior.upper_arm_mm, prior.forearm_mm]) / prior.length_sd_mm,
            p[5:11] / sd_off,
            mount_dev / sd_mount,
        ]
        if gain is not None:
            priors.append(gain.ravel() / prior.trunk_sd_mm)
        return np.concatenate([(pos / sd_w).ravel(), joint, hinge, *priors])

    p0 = np.concatenate([s0, lengths0, np.zeros(12)])
    scale = np.concatenate([[50.0] * 3, [20.0] * 2, [0.02] * 12])
    sol = least_squares(residuals, p0, x_scale=scale, method="trf", max_nfev=200)
    still_rms = _rms(positions(unpack(sol.x))[0])
    x, trunk = sol.x, None
    if still_rms > TRUNK_TRY_ABOVE_SD * sd_w:
        # The shoulder may move with the arm's posture: fitted again from the still fit's rotations, the
        # lengths back at the prior (a still fit that took trunk motion for length is no start).
        p1 = np.concatenate([sol.x[:3], [prior.upper_arm_mm, prior.forearm_mm], sol.x[5:n_still], np.zeros(3 * TRUNK_FEATURES)])
        moving = least_squares(
            residuals, p1, x_scale=np.concatenate([scale, [20.0] * (3 * TRUNK_FEATURES)]), method="trf", max_nfev=200
        )
        trunk_rms = _rms(positions(unpack(moving.x))[0])
        if still_rms - trunk_rms >= TRUNK_GAIN_MIN_MM and trunk_rms <= TRUNK_GAIN_MAX_RATIO * still_rms:
            x, sol, trunk = moving.x, moving, trunk_rms
    parts = unpack(x)
    s, l1, l2, e_u, e_f, mt_u, mt_f, gain = parts
    pos, upper, fore = positions(parts)
    mean_shoulder = s if gain is None else s + np.concatenate([upper[:, :, 1], fore[:, :, 1]], axis=1).mean(axis=0) @ gain.T
    report = {
        "arm_frames": len(wrist),
        "wrist_rms_mm": _rms(pos),
        **{f"mean_shoulder_{axis}_mm": float(v) for axis, v in zip("xyz", mean_shoulder)},
        "still_shoulder_wrist_rms_mm": still_rms,
        "trunk_motion": float(trunk is not None),
        "wrist_joint_rms_deg": math.degrees(
            float(np.sqrt(np.mean(np.arcsin(np.clip(np.einsum("ni,ni->n", flex_axis, fore[:, :, 2]), -1, 1)) ** 2)))
        ),
        "elbow_hinge_rms_deg": math.degrees(
            float(np.sqrt(np.mean(np.arcsin(np.clip(np.einsum("ni,ni->n", upper[:, :, 0], fore[:, :, 1]), -1, 1)) ** 2)))
        ),
        "optimizer_status": float(sol.status),
    }
    return {
        "imu_corrections": {"hand": np.eye(3), "upper_arm": e_u, "forearm": e_f},
        "mountings": {"upper_arm": mt_u.T, "forearm": mt_f.T},
        "upper_arm_mm": float(l1),
        "forearm_mm": float(l2),
        "shoulder_mm": s,
        "trunk_gain": np.zeros((3, TRUNK_FEATURES)) if gain is None else gain,
        "report": report,
    }


def _rms(offsets) -> float:
    """Root mean square length of ``offsets (n, 3)``."""
    return float(np.sqrt(np.mean(np.sum(np.square(offsets), axis=1))))


def mounting_errors_deg(calibration: ArmCalibration, true_mountings: Mapping[str, np.ndarray]) -> dict:
    """``{segment: deg}``: angle between calibrated and true mountings (simulated sessions)."""
    return {
        s: math.degrees(float(rotation_angle(calibration.mountings[s], np.asarray(m, float)))) for s, m in true_mountings.items()
    }
