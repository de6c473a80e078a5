"""The output stage of a tick: the merged pose smoothed, its joints rebuilt, its confidences and shares.

* :class:`Smoother`: one One-Euro filter over the wrist, the angles and the rotation's sign-continuous
  quaternion (at most one frame of delay).
* :class:`JointBuilder`: joints by Eq. (1)-(3) from the fused palm and angles with the personalised
  phalange lengths, the digits' plane-perpendicular parts from the depth joints by Eq. (5)-(6), and each
  joint pulled towards the depth joint where the camera sees it well (the pull low-passed).
* :class:`Confidences`: predicted errors into confidences, holding what is left of a hand-over's step.
* :class:`WristAngles`: wrist flexion and abduction of the output hand against the IMU chain's forearm.
* :func:`modality_poses`: each modality's own pose at the tick, for evaluation (``keep_modalities``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .. import conventions as cv
from ..hand.angles import wrist_angles
from ..hand.kinematics import forward_kinematics
from ..hand.reconstruction import reconstruct_joints
from ..hand.rotations import matrix_from_quaternion, matrix_from_rotvec, quaternion_from_matrix
from ..sensors.glove.model import confidence_from_sigma
from .depth_observations import DepthObservation, MovedDepth
from .filters import OneEuroFilter, OneEuroSettings
from .imu_chain import ImuChain, ImuPose
from .issues import IssueLog
from .merge import global_dofs, inverse_variance_merge, palm_joints_in_frame, wrist_given_rotation

#: A wrist position error of this size (mm) lowers the global confidence to exp(-1/2), 0.6.
WRIST_SCALE_MM = 20.0
#: The articulation DOFs of each digit (its flexions and its abduction), as indices into the articulation.
_DIGIT_DOFS = np.array(
    [[list(cv.ARTICULATION).index(i) for i in list(cv.FLEXION[f]) + [cv.ABDUCTION[f]]] for f in range(len(cv.FINGERS))]
)
_WRIST_LOWER, _WRIST_UPPER = cv.DOF_LOWER[cv.WRIST_DOFS], cv.DOF_UPPER[cv.WRIST_DOFS]
#: Below this norm a quaternion's vector part is taken as the rotation vector's half (no division by ~0).
_SMALL_ROTATION = 1e-12


class Output(NamedTuple):
    """The smoothed hand at a tick: ``wrist_mm (3,)``, articulation ``angles (20,)`` rad, ``rotation (3, 3)``,
    its ``quaternion (4,)`` wxyz."""

    wrist_mm: np.ndarray
    angles: np.ndarray
    rotation: np.ndarray
    quaternion: np.ndarray


class Smoother:
    """The temporal filter of the output (``smoothing``: :class:`~.options.SmoothingOptions`).

    Positions have ``position_beta``; an angle's ``beta`` goes from ``filter.beta`` to ``glove_angle_beta``
    with the glove's share of it (the glove's angles are smooth, so their cut-off may open with speed;
    depth-derived angles keep ``filter.beta``: their frame-to-frame noise would read as speed)."""

    def __init__(self, smoothing):
        self.options = smoothing
        betas = np.full(3 + len(cv.ARTICULATION), smoothing.filter.beta)
        betas[:3] = smoothing.position_beta
        self._filter = OneEuroFilter(smoothing.filter, beta=np.concatenate([betas, np.full(4, smoothing.filter.beta)]))
        self._q_prev = None

    def __call__(self, t: float, vec: np.ndarray, rot: np.ndarray, glove_share: np.ndarray) -> Output:
        """The hand filtered at ``t`` s from the pose ``vec`` (wrist mm + articulation rad, (23,)) and
        ``rot (3, 3)``; ``glove_share (20,)``: the glove's share of each angle."""
        cfg = self.options
        q = quaternion_from_matrix(rot)
        if self._q_prev is not None and np.dot(q, self._q_prev) < 0:
            q = -q
        self._filter.beta[3 : len(vec)] = cfg.filter.beta + (cfg.glove_angle_beta - cfg.filter.beta) * glove_share
        filtered = self._filter(t, np.concatenate([vec, q]))
        filtered, q_f = filtered[: len(vec)], filtered[len(vec) :]
        q_f = q_f / math.sqrt(q_f @ q_f)
        self._q_prev = q_f
        return Output(filtered[:3], filtered[3:], matrix_from_quaternion(q_f), q_f)


class JointBuilder:
    """The output joints from the fused DOFs (``perpendicular``, ``joint_merge``: as the tracker's options;
    ``noise``: :class:`~.options.NoiseOptions`; ``cutoff_hz``: the depth pull's low-pass)."""

    def __init__(self, perpendicular: bool, joint_merge: bool, noise, cutoff_hz: float, issues: IssueLog):
        self.perpendicular, self.joint_merge, self.noise, self.issues = perpendicular, joint_merge, noise, issues
        self._pull_filter = OneEuroFilter(OneEuroSettings(min_cutoff_hz=cutoff_hz, beta=0.0))

    def __call__(
        self,
        t: float,
        dofs: np.ndarray,
        rot: np.ndarray,
        wrist: np.ndarray,
        depth: DepthObservation | None,
        moved: MovedDepth | None,
        depth_share: np.ndarray,
        model,
        base_joints: np.ndarray,
    ) -> np.ndarray:
        """``(21, 3)`` mm; ``depth_share (20,)``: the depth's share of each angle (its off-plane parts count as much)."""
        palm = palm_joints_in_frame(rot, wrist, base_joints)
        perpendicular = None
        if depth is not None and depth.perpendicular is not None:
            digit_share = depth_share.reshape(-1)[_DIGIT_DOFS].sum(axis=1) / _DIGIT_DOFS.shape[1]  # the mean
            perpendicular = depth.perpendicular * digit_share[:, None]
        joints = reconstruct_joints(palm, dofs, model.phalange_lengths, perpendicular, model)
        if not np.isfinite(joints).all():
            self.issues.note(
                "numerical trouble in a tick (non-finite joints); those joints from the DOFs there", "non-finite joints"
            )
            joints = np.where(np.isfinite(joints), joints, forward_kinematics(dofs, model).joints)
        if self.joint_merge:
            # Where the camera sees a joint well, its position is better than the chain of angles
            # leading to it: per joint, the inverse-variance mean of the two positions.  That pull
            # towards the depth joint is low-passed (zero without the camera): raw, each frame's
            # noise reached the output, whose joints jittered 7x the hand's own acceleration
            # (1.65 against 0.22 mm/frame^2 while visible), and it started and stopped with a jump.
            pull = np.zeros_like(joints)
            if depth is not None and depth.consistent:
                merged, _, _ = inverse_variance_merge(
                    np.array([moved.joints, joints]),
                    np.array([depth.joint_sigma_mm, np.full_like(joints, self.noise.fused_joint_sigma_mm)]),
                )
                pull = np.where(np.isfinite(merged), merged - joints, 0.0)
            joints = joints + self._pull_filter(t, pull.reshape(-1)).reshape(joints.shape)
        return joints


class Confidences:
    """The pose given out is the merged one plus what is left of a hand-over's step, i.e. partly the pose
    before the hand-over: its predicted error holds that offset, up to the error the pose before had (the
    camera coming back after the unanchored chain drifted 60 mm is not right until the offset has decayed;
    a glove coming back to the camera's angles is about right)."""

    def __init__(self):
        self._last_sigmas = None  # predicted errors of the last pose given out: (angles (20,), rotation rad, wrist mm)

    def __call__(self, sig_a: np.ndarray, sigma_rot: float, sigma_wrist: float, offset) -> tuple[np.ndarray, float, float, bool]:
        """``(articulation confidences (20,), global confidence, rotation sigma rad, whether any angle has an
        estimate)`` from the merged sigmas and the hand-over ``offset`` (vector (23,), rotation vector (3,))."""
        off_v, off_r = offset
        before = self._last_sigmas or (np.full(len(sig_a), np.inf), math.inf, math.inf)
        sig_a = np.hypot(sig_a, np.minimum(np.abs(off_v[3:]), before[0]))
        off_w = off_v[:3]
        sigma_rot = math.hypot(sigma_rot, min(math.sqrt(off_r @ off_r), before[1]))
        sigma_wrist = math.hypot(sigma_wrist, min(math.sqrt(off_w @ off_w), before[2]))
        self._last_sigmas = (sig_a, sigma_rot, sigma_wrist)
        articulation = np.where(np.isfinite(sig_a), confidence_from_sigma(sig_a), 0.0)
        global_conf = float(confidence_from_sigma(sigma_rot)) * float(np.exp(-0.5 * (sigma_wrist / WRIST_SCALE_MM) ** 2))
        return articulation, global_conf, sigma_rot, bool(np.isfinite(sig_a).any())


def joint_confidence(dof_conf: np.ndarray, global_conf: float) -> np.ndarray:
    """``(21,)``: a joint is as confident as the least confident DOF between it and the wrist."""
    out = np.full(cv.N_HD_JOINTS, global_conf)
    flex = dof_conf[cv.FLEXION]  # (5, 3)
    abd = dof_conf[cv.ABDUCTION]
    along = np.minimum.accumulate(np.minimum(flex, abd[:, None]), axis=1)  # (5, 3)
    out[cv.FINGER_CHAINS[:, 1:]] = np.minimum(along, global_conf)
    return out


def modality_shares(articulation_share: np.ndarray, global_shares: np.ndarray, has_articulation: bool) -> np.ndarray:
    """``(3,)`` depth, glove, IMU (sum 1, or 0): half the pose is its articulation (depth or glove), half its
    place in space (depth or IMU)."""
    art = articulation_share.sum(axis=1) / articulation_share.shape[1] if has_articulation else np.zeros(2)  # the mean
    shares = 0.5 * np.array([art[0] + global_shares[0], art[1], global_shares[1]])
    return shares / shares.sum() if shares.sum() > 0 else shares


class WristAngles:
    """Wrist flexion and abduction of the output hand against the IMU chain's forearm, gliding from the
    last ones where the forearm comes back or the arm calibration changes (``noise``: the IMU error model)."""

    def __init__(self, noise):
        self.noise = noise
        self._state = (
            None  # (last output (2,) rad, hand-over offset (2,) rad, id of the arm measured with or None); None before any
        )

    def __call__(
        self, t: float, root: np.ndarray, sigma_rot: float, decay: float, chain: ImuChain, model
    ) -> tuple[np.ndarray, float]:
        """``(2,)`` rad of the output hand ``root (3, 3)`` and their predicted error (rad; inf where the forearm
        IMU is not there: the last angles are held, 0 before any).  ``decay``: the tick's factor on a hand-over offset."""
        noise = self.noise
        measured, sigma = None, math.inf
        if chain.ready(t) and math.isfinite(sigma_rot):
            *_, forearm, c_f = chain.chain_at(t)
            if c_f > 0:
                factor = 1.0 if chain.arm.calibrated else noise.uncalibrated_imu_factor
                sigma = math.hypot(sigma_rot, factor * noise.imu_rotation_sigma_rad / c_f)
                measured = within_wrist_limits(wrist_angles(root, forearm, model))
        state = self._state
        if measured is None:
            if state is None:
                return np.zeros(2), math.inf
            self._state = (state[0], state[1], None)
            return state[0].copy(), math.inf
        if state is None:  # the first measurement is taken as it is
            offset = np.zeros(2)
        else:  # the forearm IMU back after a gap, or a new arm calibration: the angles glide from the last ones
            last, offset, arm_id = state
            offset = offset * decay if arm_id == id(chain.arm) else last - measured
        out = measured + offset
        self._state = (out, offset, id(chain.arm))
        return out.copy(), math.hypot(sigma, float(np.abs(offset).max()))


def within_wrist_limits(angles: np.ndarray) -> np.ndarray:
    """Wrist flexion and abduction ``(2,)`` rad clipped to the DOF table's limits (np.clip costs twice as much)."""
    return np.minimum(np.maximum(angles, _WRIST_LOWER), _WRIST_UPPER)


def modality_poses(
    t: float,
    chain: ImuChain,
    depth: DepthObservation | None,
    readings,
    glove,
    imu: ImuPose | None,
    dofs: np.ndarray,
    joints: np.ndarray,
    glove_model,
    model,
) -> dict:
    """``{method: (dofs (N_DOF,), joints (21, 3))}`` for :data:`~.poses.METHODS` (NaN where a method has no output)."""
    nan_d, nan_j = np.full(cv.N_DOF, np.nan), np.full((cv.N_HD_JOINTS, 3), np.nan)
    out = {"fused": (dofs, joints)}
    if depth is not None:
        d = np.concatenate([global_dofs(depth.rotation, depth.wrist_mm), depth.angles[6:]])
        out["depth"] = (d, np.asarray(depth.pose.joints, float))
    else:
        out["depth"] = (nan_d, nan_j)
    for name in ("glove", "glove_calibrated", "glove_imu"):
        out[name] = (nan_d.copy(), nan_j)
    if glove is not None:
        uncal = glove_model.predict(readings[None]).angles[0]
        out["glove"][0][cv.ARTICULATION] = uncal
        out["glove_calibrated"][0][cv.ARTICULATION] = glove.angles[0]
        if imu is not None and np.isfinite(imu.wrist_sigma_mm):
            d = np.zeros(cv.N_DOF)
            d[:6] = global_dofs(imu.rotation, imu.wrist_mm)
            d[cv.ARTICULATION] = glove.angles[0]
            *_, forearm, c_f = chain.chain_at(t)
            if c_f > 0:  # the chain's own hand against its forearm
                d[cv.WRIST_DOFS] = within_wrist_limits(wrist_angles(imu.rotation, forearm, model))
            out["glove_imu"] = (d, forward_kinematics(d, model).joints)
    return out


def rotvec_from_quaternion(q: np.ndarray) -> np.ndarray:
    """``(3,)`` rad from a unit quaternion ``(4,)`` wxyz."""
    q = q if q[0] >= 0 else -q
    s = math.sqrt(float(q[1] ** 2 + q[2] ** 2 + q[3] ** 2))
    if s < _SMALL_ROTATION:
        return 2.0 * q[1:]
    return (2.0 * math.atan2(s, float(q[0])) / s) * q[1:]


def load_compiled_geometry(model) -> None:
    """Call the compiled functions a tracker's tick uses once (``model``: its hand), so that the first tick does not load them (0.2 s
    for a process's first numba function): a live application's first pose would be that late."""
    palm = model.rest_joints[cv.PALM_JOINTS]
    reconstruct_joints(palm, np.zeros(cv.N_DOF), model=model)
    inverse_variance_merge(np.zeros((2, 1)), np.ones((2, 1)))
    matrix_from_quaternion(quaternion_from_matrix(matrix_from_rotvec(np.zeros(3))))
    wrist_given_rotation(palm, palm[1:] - palm[0], np.eye(3))
