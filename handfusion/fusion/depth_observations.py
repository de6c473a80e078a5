"""The depth stage: depth frames (or poses estimated beforehand) in, :class:`DepthObservation` per frame out.

A frame is queued until a tick consumes it, and estimated then (the depth network, searching a lost hand
only every ``search_every``-th frame): every IMU sample up to the tick is in by then, so the arm chain's
predicted wrist and hand frame at the frame's time are the same whatever order the samples came in, and
the crop follows them where the previous pose fails (:class:`~handfusion.sensors.depth.crop.CropPrior`).
A frame's pose is then *derived* once: its fixed-plane angles, DOF confidences, the rigid
palm's hand frame, the Eq. (5)-(6) off-plane parts; a pose whose palm fits no rigid palm is no hand.  The
calibrated IMU chain gates it (a hand confused with an object disagrees with the chain), and a tick later
than the frame sees it moved by the chain's motion in between (:func:`moved_to`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .. import conventions as cv
from ..hand.angles import angles_from_joints
from ..hand.reconstruction import merge_perpendicular, perpendicular_components
from ..hand.rotations import rotvec_from_matrix
from ..sensors.depth.cascade import DepthPoseCascade
from ..sensors.depth.crop import CropPrior
from ..sensors.depth.pose import DepthPose, KeptPose
from .admission import TIME_EPS_S
from .imu_chain import ImuChain, ImuPose
from .issues import IssueLog
from .merge import dof_confidence_from_joints, palm_joints_in_frame, rigid_palm_fit, sigma_from_confidence

#: The palm confidence a depth frame's predicted errors are divided by is at least this (a frame of
#: doubtful palm joints is still a measurement, not an infinitely wrong one).
MIN_PALM_CONFIDENCE = 0.05
#: The IMU chain's crop prior: the true palm within this many of the chain's wrist sigmas, and within
#: these bounds (mm): the palm centre lies about 40 mm from the wrist, so a tighter radius misses
#: it on a rotation error, and a wider one takes in the forearm and the other hand.
PRIOR_WRIST_SIGMAS = 3.0
PRIOR_RADIUS_MM = (60.0, 150.0)


def crop_prior(imu: ImuPose | None) -> CropPrior | None:
    """Where the anchored IMU chain ``imu`` puts the hand, as a crop prior (None where it does not place the wrist)."""
    if imu is None or not math.isfinite(imu.wrist_sigma_mm) or not np.all(np.isfinite(imu.wrist_mm)):
        return None
    radius = float(np.clip(PRIOR_WRIST_SIGMAS * imu.wrist_sigma_mm, *PRIOR_RADIUS_MM))
    rotation = imu.rotation if np.all(np.isfinite(imu.rotation)) else None
    return CropPrior(imu.wrist_mm, rotation, radius_mm=radius)


@dataclass(frozen=True, eq=False)
class DepthObservation:
    """What the fusion reads of one depth frame with a hand (mm, rad, confidences in [0, 1]).

    Attributes:
        time_s: the frame's time on the tracker's clock.
        pose: the :class:`~handfusion.sensors.depth.pose.DepthPose` it was derived from.
        angles: ``(N_DOF,)`` fixed-plane angles of its joints (NaN where a digit is degenerate).
        dof_confidence: ``(N_DOF,)``; 0 where there is no angle.
        rotation, wrist_mm: ``(3, 3)``, ``(3,)`` the rigid palm fitted to its palm joints.
        palm_confidence: its least confident palm joint.
        perpendicular: ``(5, 3)`` the digits' plane-perpendicular parts (Eq. (5)-(6)), or None.
        is_label: confident enough to calibrate from (``label_confidence``).
        joint_confidence: ``(21,)`` clipped to [0, 1].
        articulation_sigma_rad: ``(20,)`` predicted error of its articulation angles.
        joint_sigma_mm: ``(21, 3)`` predicted error of its joints.
        consistent: it agrees with the calibrated IMU chain (always True without one).
    """

    time_s: float
    pose: DepthPose
    angles: np.ndarray
    dof_confidence: np.ndarray
    rotation: np.ndarray
    wrist_mm: np.ndarray
    palm_confidence: float
    perpendicular: np.ndarray | None
    is_label: bool
    joint_confidence: np.ndarray
    articulation_sigma_rad: np.ndarray
    joint_sigma_mm: np.ndarray
    consistent: bool

    @property
    def articulation_angles(self) -> np.ndarray:
        """``(20,)`` rad, the articulation DOFs of :attr:`angles`."""
        return self.angles[cv.ARTICULATION]


#: A glove label's confidence falls as ``1 / (1 + ((gap - a) / a)^2)`` where its angle is more than
#: ``a`` rad from the angle of the network's joints, before the model fit moved them: one of the two is
#: wrong there, and the glove learnt it (docs/fusion.md, step 2).
GLOVE_LABEL_AGREEMENT_RAD = 0.05


def glove_labels(observations, model) -> tuple[np.ndarray, np.ndarray]:
    """The glove calibration's labels of ``observations`` (n DepthObservations): ``(n, 20)`` rad, the
    articulation angles of their joints under the hand ``model``, and ``(n, 20)`` their confidences:
    the DOF confidences, lowered where the network's joints (:attr:`~handfusion.sensors.depth.pose.DepthPose.joints_before_fit`)
    give another angle (:data:`GLOVE_LABEL_AGREEMENT_RAD`)."""
    fitted = np.array([o.pose.joints for o in observations])
    network = np.array([o.pose.joints_before_fit for o in observations])
    with np.errstate(invalid="ignore"):  # degenerate joints give NaN angles: no label
        angles = angles_from_joints(np.concatenate([fitted, network]), "fixed", model)[:, cv.ARTICULATION]
    labels, gap = angles[: len(fitted)], np.abs(angles[: len(fitted)] - angles[len(fitted) :])
    a = GLOVE_LABEL_AGREEMENT_RAD
    fall = 1.0 / (1.0 + (np.maximum(np.nan_to_num(gap, nan=np.inf) - a, 0.0) / a) ** 2)
    conf = np.array([o.dof_confidence for o in observations])[:, cv.ARTICULATION] * fall
    return labels, conf


class MovedDepth(NamedTuple):
    """A depth hand moved to a tick: rotation ``(3, 3)``, joints ``(21, 3)`` mm, palm-fit wrist ``(3,)`` mm."""

    rotation: np.ndarray
    joints: np.ndarray
    wrist_mm: np.ndarray


class _Derived(NamedTuple):
    """The numbers of one pose derived under a calibration state (its joints and confidences to check)."""

    joints: np.ndarray
    confidence: np.ndarray
    rotation: np.ndarray
    wrist_mm: np.ndarray
    rms_mm: float
    angles: np.ndarray
    dof_confidence: np.ndarray
    perpendicular: np.ndarray | None
    palm_confidence: float


class DepthStage:
    """Depth frames and poses from the push to the ticks that use them.

    ``noise``, ``gates``, ``admission``: the tracker's :class:`~.options.NoiseOptions`,
    :class:`~.options.GateOptions`, :class:`~.options.AdmissionOptions`; ``perpendicular``: derive the
    off-plane parts; ``search_every``: while the hand is lost, only every this many frames is searched."""

    def __init__(
        self,
        noise,
        gates,
        admission,
        perpendicular: bool,
        search_every: int,
        side: str,
        issues: IssueLog,
        estimator=None,
        intrinsics=None,
        depth_unit_mm: float | None = None,
    ):
        self.noise, self.gates, self.admission = noise, gates, admission
        self.perpendicular, self.search_every, self.side, self.issues = perpendicular, search_every, side, issues
        self.estimator, self.intrinsics, self.depth_unit_mm = estimator, intrinsics, depth_unit_mm
        self.last_pose: DepthPose | None = None  # the last frame's pose as the fusion took it (the estimator's prior)
        self._lost_frames = 0
        self.queue: deque[tuple] = deque()  # (time s, number, DepthPose or frame (H, W)) not yet consumed by a tick
        self.current: DepthObservation | None = None  # the latest consumed frame with a hand
        self._ahead = None  # (times, joints, confidences) of depth poses announced to come (batch)
        self._derived_ahead: dict[float, _Derived] = {}  # time -> numbers of an announced pose under this calibration state
        self.rejected = 0  # depth poses inconsistent with the IMU chain
        self.implausible = 0  # depth poses that are no hand (palm fits no rigid palm)
        self.taken = 0  # frames and poses put so far
        # Each frame's pose, by its number, where asked for (batch), as a DepthPoseSequence keeps it: a
        # pose holds its model fit, crop and timings too, a recording's of them tens of MB.
        self.kept: dict[int, KeptPose] | None = None
        self._behind_frames: set[int] = set()  # numbers of poses put while a frame before them waited

    def estimate(self, depth: np.ndarray, prior: CropPrior | None = None) -> DepthPose:
        """The hand in one depth frame ``(H, W)`` (the shipped networks, :class:`DepthPoseCascade`, loaded on
        the first frame if no estimator was given); ``prior``: where another sensor puts the hand, tried where
        the previous pose fails."""
        if self.estimator is None:  # the networks are loaded where frames come
            self.estimator = DepthPoseCascade.default()
        if self.intrinsics is None:
            raise ValueError("depth frames need the camera's intrinsics (Tracker(intrinsics=...))")
        last = self.last_pose
        if last is not None and not last.hand_found:
            # A lost hand is searched for in every ``search_every``-th frame: a search from scratch
            # costs two or three network passes, and the glove and IMUs carry the pose meanwhile.
            self._lost_frames += 1
            if self._lost_frames % self.search_every:
                return DepthPose.not_found(f"hand lost: searched every {self.search_every} frames")
        else:
            self._lost_frames = 0
        # A found hand is re-cropped about its own palm in the next frame anyway, so a search makes
        # one pass, not the estimator's default two (it keeps the latency of a search near a frame's).
        return self.estimator.estimate(
            depth,
            self.intrinsics,
            self.depth_unit_mm,
            last,
            side=self.side,
            refine=bool(last is not None and last.hand_found),
            prior=prior,
        )

    def put(self, t: float, pose: DepthPose) -> None:
        """A frame's pose at ``t`` s (tracker clock), for the ticks from ``t`` on."""
        # Behind a frame still to be estimated it becomes the last pose only when its tick takes it:
        # that frame's estimate starts from the pose before it, whenever the samples arrived.
        if any(isinstance(item, np.ndarray) for _, _, item in self.queue):
            self._behind_frames.add(self.taken)
        else:
            self.last_pose = pose
        self._keep(self.taken, pose)
        self.queue.append((t, self.taken, pose))
        self.taken += 1

    def put_frame(self, t: float, depth: np.ndarray) -> None:
        """A depth frame ``(H, W)`` at ``t`` s, estimated when a tick takes it (module docstring)."""
        self.queue.append((t, self.taken, depth))
        self.taken += 1

    def keep_poses(self) -> None:
        """From now on keep each frame's pose (:attr:`kept`, by the frame's number), as the fusion took
        it (its :class:`~handfusion.sensors.depth.pose.KeptPose`)."""
        if self.kept is None:
            self.kept = {}

    def estimate_pending(self, chain: ImuChain) -> None:
        """Estimate the queued frames no tick took yet (the end of a recording), so each frame has its pose."""
        self.queue = deque((td, k, self._estimated(td, k, item, chain)) for td, k, item in self.queue)

    def _keep(self, k: int, pose: DepthPose) -> None:
        if self.kept is not None:
            self.kept[k] = KeptPose.of(pose)

    def _estimated(self, td: float, k: int, item, chain: ImuChain) -> DepthPose:
        """The pose of a queued item: a pose as it is, a frame estimated with the chain's prior at ``td``."""
        if isinstance(item, DepthPose):
            if k in self._behind_frames:
                self._behind_frames.discard(k)
                self.last_pose = item
            return item
        pose = self.estimate(item, crop_prior(chain.pose(td)))
        self.last_pose = pose
        self._keep(k, pose)
        return pose

    def expect(self, timestamps, poses) -> None:
        """The depth poses to come (``timestamps (m,)`` s, a DepthPoseSequence): each is then derived
        together with the others due before the next calibration."""
        self._ahead = (np.asarray(timestamps, float), np.asarray(poses.joints, float), np.asarray(poses.confidence, float))

    def forget_derived(self) -> None:
        """The hand shape changed: poses derived ahead under the one before are derived again."""
        self._derived_ahead = {}

    def consume(self, t: float, chain: ImuChain, model, base_joints: np.ndarray, next_calibration_s: float):
        """Yield a :class:`DepthObservation` of each queued frame up to the tick ``t`` s with a hand (made
        :attr:`current` as it is yielded: what the caller does with it, e.g. anchoring the chain, counts for
        the next one's gate).  ``next_calibration_s``: frames announced up to then are derived together."""
        while self.queue and self.queue[0][0] <= t + TIME_EPS_S:
            td, k, item = self.queue.popleft()
            pose = self._estimated(td, k, item, chain)
            d = self._derive(td, pose, model, base_joints, next_calibration_s)
            if d is None:
                continue  # the last found hand stays in use while it is recent enough
            consistent = self._consistent_with_imu(td, d, chain)
            if not consistent:
                self.rejected += 1
            noise = self.noise
            palm_conf = float(d.palm_confidence)
            joint_conf = np.clip(np.asarray(pose.confidence, float), 0.0, 1.0)
            # What the (usually two) ticks that use this frame read of it, computed once.
            obs = DepthObservation(
                td,
                pose,
                d.angles,
                d.dof_confidence,
                d.rotation,
                d.wrist_mm,
                palm_conf,
                d.perpendicular,
                bool(palm_conf >= self.gates.label_confidence),
                joint_conf,
                sigma_from_confidence(d.dof_confidence[cv.ARTICULATION], noise.depth_angle_sigma_rad),
                np.repeat(sigma_from_confidence(joint_conf, noise.depth_joint_sigma_mm)[:, None], 3, 1),
                consistent,
            )
            self.current = obs
            yield obs

    def _derive(self, td: float, pose: DepthPose, model, base_joints, next_calibration_s: float) -> _Derived | None:
        """The numbers of a depth pose (None without a hand, or for a palm that fits no rigid palm)."""
        if not pose.hand_found or not np.isfinite(pose.joints).all():
            return None
        d = self._derived_ahead.pop(td, None)
        if d is None or not (np.array_equal(d.joints, pose.joints) and np.array_equal(d.confidence, pose.confidence)):
            d = self._derive_ahead(td, pose, model, base_joints, next_calibration_s)
        # Every palm joint counts here: a weighted fit to one confident joint of garbage fits perfectly.
        if not d.rms_mm <= self.admission.depth_max_palm_rms_mm:  # no rigid palm fits: not a hand (garbage)
            self.implausible += 1
            self.issues.note(
                f"depth: {self.implausible} hand poses whose palm joints fit no rigid palm "
                f"(RMS > {self.admission.depth_max_palm_rms_mm:g} mm) ignored",
                "depth implausible",
            )
            return None
        return d

    def _derive_ahead(self, td: float, pose: DepthPose, model, base_joints, next_calibration_s: float) -> _Derived:
        """:meth:`_derive`'s numbers for this pose, in one vectorised pass with the announced poses due up
        to ``next_calibration_s`` (they share this calibration state); those are kept."""
        joints, conf, times = pose.joints[None], np.asarray(pose.confidence, float)[None], np.array([td])
        if self._ahead is not None:
            t_ahead, j_ahead, c_ahead = self._ahead
            sel = np.arange(
                np.searchsorted(t_ahead, td, side="right"), np.searchsorted(t_ahead, max(next_calibration_s, td), side="right")
            )
            sel = sel[np.isfinite(j_ahead[sel]).all(axis=(1, 2))]
            joints, conf, times = (
                np.concatenate([joints, j_ahead[sel]]),
                np.concatenate([conf, c_ahead[sel]]),
                np.concatenate([times, t_ahead[sel]]),
            )
        c = np.clip(conf, 0.0, 1.0)
        palm = joints[:, cv.PALM_JOINTS]
        rot, wrist, _ = rigid_palm_fit(palm, base_joints, c[:, cv.PALM_JOINTS])
        rms = np.sqrt(np.mean(np.sum((palm_joints_in_frame(rot, wrist, base_joints) - palm) ** 2, -1), -1))
        with np.errstate(invalid="ignore", divide="ignore"):  # degenerate joints (garbage) give NaN, handled below
            angles = angles_from_joints(joints, "fixed", model)
            perpendicular = [None] * len(times)
            if self.perpendicular:
                chain = c[:, cv.FINGER_CHAINS]
                merged = merge_perpendicular(
                    perpendicular_components(joints, model, angles), np.minimum(chain[..., :-1], chain[..., 1:])
                )
                perpendicular = np.where(np.isfinite(merged), merged, 0.0)  # degenerate digits
        dof_conf = np.where(np.isfinite(angles), dof_confidence_from_joints(c), 0.0)  # no angle where it is degenerate
        derived = [
            _Derived(
                joints[k],
                conf[k],
                rot[k],
                wrist[k],
                float(rms[k]),
                angles[k],
                dof_conf[k],
                perpendicular[k],
                c[k, cv.PALM_JOINTS].min(),
            )
            for k in range(len(times))
        ]
        self._derived_ahead.update(zip(times[1:].tolist(), derived[1:]))
        return derived[0]

    def _consistent_with_imu(self, td: float, d: _Derived, chain: ImuChain) -> bool:
        """Whether a depth pose agrees with the calibrated IMU chain's prediction within
        ``gate_sigmas`` of their joint predicted error (a hand confused with an object fails it)."""
        if chain.arm is None or not chain.arm.calibrated:
            return True
        imu = chain.pose(td)
        if imu is None:
            return True
        noise, k = self.noise, self.gates.gate_sigmas
        c = max(d.palm_confidence, MIN_PALM_CONFIDENCE)
        turn = rotvec_from_matrix(d.rotation @ imu.rotation.T)
        angle = math.sqrt(turn @ turn)  # np.linalg.norm's arithmetic, without its dispatch
        if angle > k * math.hypot(noise.depth_rotation_sigma_rad / c, imu.rotation_sigma_rad):
            return False
        gap = d.wrist_mm - imu.wrist_mm
        distance = math.sqrt(gap @ gap)
        return not (
            math.isfinite(imu.wrist_sigma_mm) and distance > k * math.hypot(noise.depth_wrist_sigma_mm / c, imu.wrist_sigma_mm)
        )


def moved_to(t: float, obs: DepthObservation, imu_now: ImuPose | None, chain: ImuChain, enabled: bool) -> MovedDepth:
    """The depth hand of ``obs`` moved to the tick ``t`` s.

    The anchored IMU chain's motion from the frame's time to ``t`` (its rotation, and its wrist's
    displacement) moves the depth hand rigidly about its wrist; without the chain at both times (or not
    ``enabled``) the frame is used as it is."""
    td = obs.time_s
    if not enabled or imu_now is None or t - td <= TIME_EPS_S:
        return MovedDepth(obs.rotation, obs.pose.joints, obs.wrist_mm)
    before = chain.pose(td)
    if before is None:
        return MovedDepth(obs.rotation, obs.pose.joints, obs.wrist_mm)
    turn = imu_now.rotation @ before.rotation.T
    shift = imu_now.wrist_mm - before.wrist_mm
    if not np.isfinite(shift).all():  # the chain's wrist is not placed (only its rotation)
        shift = np.zeros(3)
    wrist = obs.wrist_mm
    return MovedDepth(turn @ obs.rotation, (obs.pose.joints - wrist) @ turn.T + wrist + shift, wrist + shift)
