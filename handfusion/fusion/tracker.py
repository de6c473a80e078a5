"""The fusion tracker: glove, IMU and depth streams in, one hand pose per output tick out.

This module holds the :class:`Tracker` and its tick; each stage is a module of its own:
:mod:`.admission` (which samples are taken, and the checks of what is pushed), :mod:`.imu_chain`
(AHRS, arm chain, anchors, drift), :mod:`.depth_observations` (depth frames into
:class:`~.depth_observations.DepthObservation`), :mod:`.self_calibration` (labels and fits),
:mod:`.handover` (the merge and the hand-over), :mod:`.output` (smoothing, joints, confidences),
:mod:`.batch` (a whole recording).

Streams arrive at their own rates, each sample with its timestamp (s).  Output ticks lie on a
fixed grid (``k / timing.output_hz``, default 60 Hz; options: :mod:`.options`).  A tick is fused once every stream that is still
alive has delivered what it will deliver up to that time: a sample at or after the tick, or a
last sample so recent that the next one (by the stream's own rate) must fall after the tick; a
stream silent for ``timing.stale_s`` past the tick (in the other streams' data) holds it back no
longer.  The result depends on the samples only, not on how they were chunked or interleaved, so the batch API (:func:`~.batch.track_recording`,
which pushes a recording in time order) and the streaming API give the same poses.

At each tick (see :mod:`.merge` for the rules, ``docs/fusion.md`` for the measured reasons):

1. Depth frames up to the tick are consumed (:mod:`.depth_observations`): one consistent with the IMU chain anchors the chain's
   wrist; a confident one is also a label (glove pairs, hand shape, IMU arm calibration).
2. Every ``calibration.interval_s`` the labels gathered so far calibrate the glove and the hand
   shape; the IMU arm chain is refitted at growing intervals.  Occluded periods use the result,
   so calibration runs online, inside the tracker.  The two heavy fits (the glove mapping's refit,
   the arm chain) run in a worker process (:mod:`.background`) from that tick's data and take
   effect six calibration ticks later (``calibration.background``; :mod:`.self_calibration`): ticks meanwhile do not wait
   for them, and the poses do not depend on where or how fast they ran.
3. Articulation: depth-derived angles (fixed-plane) and calibrated glove angles merged per DOF by
   their predicted errors (:mod:`.handover`).  Global pose: the rotation of the rigid palm fitted to the depth joints
   merged with the calibrated IMU chain's, then the wrist the depth palm implies under it merged
   with the anchored chain's (whose error grows with the time since the last depth anchor).
4. Hand-over: when a modality appears or disappears, the step it would cause is spread out
   (decaying over ``smoothing.handover_s``); then a One-Euro filter (at most one frame of delay).
5. Joints (:mod:`.output`) by Eq. (1)–(3) from the fused palm and angles with the personalised phalange lengths,
   the digits' plane-perpendicular parts merged from the depth joints by Eq. (5)–(6), and each
   joint merged with the depth joint where the camera sees it well.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .. import conventions as cv
from ..camera import intrinsics_from_metadata
from ..hand.model import HandModel, default_hand
from ..sensors.depth.pose import DepthPose, DepthPoseSequence
from ..sensors.glove.drift import DriftSettings, DriftTracker
from ..sensors.glove.model import GloveModel, confidence_from_sigma
from ..sensors.glove.wear_normaliser import OnlineNormalisationSettings, WearNormaliser
from ..sensors.imu.calibration import CalibrationError, nominal_mountings
from ..wearable import SEGMENTS
from .admission import TICK_EPS, TIME_EPS_S, Admission, check_depth_pose, check_imu, check_numbers, check_times
from .depth_observations import DepthStage, glove_labels, moved_to
from .glove_readers import GloveReaders
from .glove_wear import GloveWearStage
from .handover import HandOver, merge_articulation, merge_global, modality_refs
from .imu_chain import ImuChain
from .issues import IssueLog
from .options import TrackerOptions
from .output import (
    Confidences,
    JointBuilder,
    Output,
    Smoother,
    WristAngles,
    joint_confidence,
    load_compiled_geometry,
    modality_poses,
    modality_shares,
    rotvec_from_quaternion,
)
from .poses import CalibrationState, FusedPose
from .self_calibration import SelfCalibration

#: s of glove readings kept (a depth label looks up the readings at its time, a frame or two back).
_GLOVE_KEEP_S = 2.0


class Tracker:
    """Streaming fusion of one glove, three IMUs and one depth camera; not thread-safe.

    Push samples with :meth:`push_glove`, :meth:`push_imu` and :meth:`push_depth` (each returns the
    :class:`FusedPose` of every tick it completed) and call :meth:`finish` at the end.

    Args:
        side: ``"right"`` or ``"left"``: the hand wearing the glove.
        glove_model: the glove estimator (default: the shipped model).
        depth_estimator: what estimates raw depth frames (a :class:`~handfusion.sensors.depth.DepthPoseEstimator`
            or :class:`~handfusion.sensors.depth.cascade.DepthPoseCascade`; the shipped cascade, loaded on the
            first frame, if None); not needed when depth poses are pushed.
        intrinsics, depth_unit_mm: the depth camera.
        nominal_mountings: ``{segment: (3, 3)}`` the IMUs' design mountings (:func:`~handfusion.sensors.imu.nominal_mountings`).
        rates_hz: nominal rate of each stream (``glove``, ``depth``, ``imu/<segment>``).
        options: :class:`~.options.TrackerOptions`.
        template: the hand model the shape estimate starts from (default: ``default_hand(side)``).
        upper_arm_offset_mm: ``(3,)`` mm, where the upper-arm IMU sits (from the elbow, segment frame;
            default: the standard placement): the lever arm of the shoulder's acceleration.

    Its stages, in the order a sample passes them (each a module of :mod:`handfusion.fusion`):
    ``admission`` (:class:`~.admission.Admission`), ``imu`` (:class:`~.imu_chain.ImuChain`), ``depth``
    (:class:`~.depth_observations.DepthStage`), ``self_calibration``
    (:class:`~.self_calibration.SelfCalibration`); the merge, hand-over and output stages are the tick's.
    """

    def __init__(
        self,
        side: str = "right",
        glove_model: GloveModel | None = None,
        depth_estimator=None,
        intrinsics=None,
        depth_unit_mm: float | None = None,
        nominal_mountings=None,
        rates_hz=None,
        options: TrackerOptions = TrackerOptions(),
        template: HandModel | None = None,
        upper_arm_offset_mm=None,
    ):
        self.side = cv.check_side(side)
        self.options = cfg = options
        template = default_hand(self.side) if template is None else template
        # The default: the shipped models on per-wear normalised readings (docs/fusion.md, "The glove's wear").
        glove_model = glove_model_in = GloveModel.default(normalised=True) if glove_model is None else glove_model
        self._nominal_hz = {
            "glove": cfg.timing.glove_hz,
            "depth": cfg.timing.depth_hz,
            **{f"imu/{s}": cfg.timing.imu_hz for s in SEGMENTS},
        }
        rates = {**self._nominal_hz, **dict(rates_hz or {})}
        self._issues = IssueLog()
        self.wear_normaliser = None
        if glove_model.wear_normalised:
            # A model on per-wear normalised readings: the wear's normalisation is followed from the
            # first seconds (drift and re-donnings included) and the readings are mapped into the
            # frame of the training wears' median, which the model and its calibration stay in.
            self._glove_reference = glove_model.population_normalisation()
            self.wear_normaliser = WearNormaliser(
                self._glove_reference, OnlineNormalisationSettings(rate_hz=float(rates["glove"])), self._glove_reference.range_pf
            )
            glove_model = glove_model.for_wear(self._glove_reference)
        self.glove_model = glove_model
        # The wear normaliser follows drift itself.
        self.glove_drift = (
            DriftTracker(self.glove_model, DriftSettings(rate_hz=float(rates["glove"])))
            if cfg.calibration.glove_drift and self.wear_normaliser is None
            else None
        )
        # (t, readings, the wear's readings-only normalisation or None, whether measured on the wear, the readings
        # as the raw companion's calibrator reads them) of the last seconds
        self._glove = deque()
        self._wear_events = deque()  # (t, kind, payload) of glove samples, for the tick at or after t
        self.glove_wears = 1  # wears of the glove so far (re-donnings + 1), as the ticks have seen them
        # Re-donnings of the glove, and (a per-wear normalised model) the wear's normalisation from the labels.
        self.glove_wear = GloveWearStage.for_tracker(glove_model_in, cfg.calibration, float(rates["glove"]))
        # The stages, in the order a sample passes them.
        self.admission = Admission(cfg.admission, rates, cfg.timing.stale_s, self._issues)
        self.imu = ImuChain(
            cfg.noise, cfg.imu, nominal_mountings, self.side, *(() if upper_arm_offset_mm is None else (upper_arm_offset_mm,))
        )
        self.depth = DepthStage(
            cfg.noise,
            cfg.gates,
            cfg.admission,
            cfg.perpendicular,
            cfg.search_every,
            self.side,
            self._issues,
            depth_estimator,
            intrinsics,
            depth_unit_mm,
        )
        # What reads the glove: the model, and for a normalised one its raw companion where the wear's normalisation fails.
        self.glove_readers = GloveReaders(self.glove_model, glove_model_in, self.glove_wear, cfg, float(rates["glove"]))
        self.self_calibration = SelfCalibration(
            self.glove_readers.calibration, cfg.imu, self.glove_readers.calibrated_model, template, self.imu, self._issues
        )
        self._scoring = []  # (label, its glove sample) since the last calibration tick, for the readers' choice
        self._handover = HandOver(cfg.timing.output_hz, cfg.smoothing.handover_s, self._issues)
        self._smoother = Smoother(cfg.smoothing)
        self._joints = JointBuilder(
            cfg.perpendicular, cfg.joint_merge, cfg.noise, cfg.smoothing.joint_merge_cutoff_hz, self._issues
        )
        self._confidences = Confidences()
        self._wrist_angles = WristAngles(cfg.noise)
        self._next_tick = None  # index of the next output tick (its time: index / output_hz)
        self._last_out = None  # the Output of the last tick
        load_compiled_geometry(template)

    @classmethod
    def for_recording(cls, recording, **kwargs) -> Tracker:
        """A tracker set up from a recording's metadata (hand side, IMU placements, camera, rates)."""
        inputs = ("glove", "depth", *(f"imu/{s}" for s in SEGMENTS))
        rates = {n: s.rate_hz for n, s in recording.streams.items() if n in inputs and len(s) > 1 and np.isfinite(s.rate_hz)}
        return cls.from_metadata(recording.metadata, rates_hz=rates, **kwargs)

    @classmethod
    def from_metadata(cls, metadata: dict, rates_hz=None, **kwargs) -> Tracker:
        """A tracker set up from session metadata (a recording's, or a live session's sources')."""
        meta = metadata
        side = (meta.get("user") or {}).get("side", meta.get("side", "right"))
        try:
            mountings = nominal_mountings(meta)
        except CalibrationError:
            mountings = None
        intr = intrinsics_from_metadata(meta) if "camera" in meta else None
        placements = (meta.get("imus") or {}).get("placements") or []
        offsets = [p.get("offset_mm") for p in placements if isinstance(p, dict) and p.get("segment") == "upper_arm"]
        if offsets and "upper_arm_offset_mm" not in kwargs:
            kwargs["upper_arm_offset_mm"] = np.asarray(offsets[0], float)
        return cls(
            side=side,
            intrinsics=intr,
            depth_unit_mm=intr.depth_unit_mm if intr else None,
            nominal_mountings=mountings,
            rates_hz=rates_hz,
            **kwargs,
        )

    # ------------------------------------------------------------------ what the stages know

    @property
    def issues(self) -> list[str]:
        """Trouble seen so far, one line per kind (the newest of each kind)."""
        return self._issues.lines

    @property
    def late_samples(self) -> int:
        """Samples dropped: out of time order, repeated, or while a clock re-synchronised."""
        return self.admission.late_samples

    @property
    def clock_resyncs(self) -> int:
        """Times a stream's clock was re-synchronised to the others'."""
        return self.admission.clock_resyncs

    @property
    def gaps_skipped(self) -> int:
        """Silences of every stream longer than ``max_gap_s``, not filled with ticks."""
        return self.admission.gaps_skipped

    @property
    def depth_rejected(self) -> int:
        """Depth poses inconsistent with the IMU chain."""
        return self.depth.rejected

    @property
    def depth_implausible(self) -> int:
        """Depth poses that are no hand (their palm joints fit no rigid palm)."""
        return self.depth.implausible

    @property
    def filters(self) -> dict:
        """``{segment: OrientationFilter}``: each IMU's causal AHRS."""
        return self.imu.filters

    @property
    def arm(self):
        """The :class:`~handfusion.sensors.imu.ArmCalibration` in use (None without the IMUs' mountings)."""
        return self.imu.arm

    @property
    def calibrator(self):
        """The glove's :class:`~handfusion.sensors.glove.GloveCalibrator`."""
        return self.self_calibration.calibrator

    @property
    def model(self) -> HandModel:
        """The user's hand as self-calibration has shaped it so far."""
        return self.self_calibration.model

    def calibration_state(self) -> CalibrationState:
        """What self-calibration has learnt so far: bone lengths, knuckles, glove refits, the arm calibration."""
        return self.self_calibration.state()

    @property
    def last_depth_pose(self) -> DepthPose | None:
        """The pose of the last depth frame estimated or pushed, as the fusion took it (a frozen frame is
        no hand); None before any.  A pushed frame is estimated when the tick that takes it comes."""
        return self.depth.last_pose

    @property
    def depth_frames_taken(self) -> int:
        """How many depth frames (or poses) the tracker has taken so far (a frame dropped as late is not)."""
        return self.depth.taken

    def keep_depth_poses(self) -> None:
        """Keep, from now on, the pose of every depth frame taken (:meth:`kept_depth_poses`).

        What reprocessing needs to run the fusion again without the network: the poses of a recording's
        frames given back as pushed poses (or to :meth:`expect_depth_poses`) give the same fused poses."""
        self.depth.keep_poses()

    def kept_depth_poses(self, numbers) -> DepthPoseSequence:
        """The poses of the depth frames numbered ``numbers`` (0, 1, ... in the order taken, as
        :attr:`depth_frames_taken` counts them) kept since :meth:`keep_depth_poses`; a number < 0 (no
        frame taken yet) is no hand, "dropped as late".  Frames still waiting for their tick are
        estimated by :meth:`finish`."""
        kept, dropped = self.depth.kept or {}, DepthPose.not_found("dropped as late")
        return DepthPoseSequence.from_poses([kept.get(int(k), dropped) for k in numbers])

    def expect_depth_poses(self, timestamps, poses) -> None:
        """Announce the depth poses that will be pushed (``timestamps (m,)`` s, a
        :class:`~handfusion.sensors.depth.pose.DepthPoseSequence`), as reprocessing a recording knows
        them: each is then derived together with the others due before the next calibration tick, in one
        vectorised pass (faster; the fused poses are the same with or without it).  Only poses pushed with
        the same joints and confidences at these times use it."""
        self.depth.expect(timestamps, poses)

    # ------------------------------------------------------------------ input

    def _admit(self, name: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`.admission.Admission.admit`; the first sample taken sets the first tick."""
        keep, u = self.admission.admit(self.admission.streams[name], t)
        if self._next_tick is None and keep.any():
            self._next_tick = math.ceil(float(u[keep][-1]) * self.options.timing.output_hz - TICK_EPS)
        return keep, u

    def push_glove(self, timestamp: float, readings) -> list[FusedPose]:
        """One glove sample: ``readings (S,)`` pF (NaN for a missing sensor).  A wrong shape is a
        ``ValueError``; missing, dead, saturated or frozen readings only lower the glove's confidence."""
        t = check_times(timestamp, "glove", single=True)
        r = check_numbers(readings, "glove readings")
        if r.shape != (self.glove_model.n_sensors,):
            raise ValueError(
                f"glove readings must be ({self.glove_model.n_sensors},) pF for this glove model, got shape {r.shape}"
            )
        keep, u = self._admit("glove", t)
        if keep[0] and not self.admission.frozen("glove", r[None])[0]:
            tg = float(u[0])
            began = self.glove_wear.push(tg, r) if self.glove_wear is not None else None
            if began is not None:
                self._glove_wear_found(tg, began, "its sensors no longer read as one wear")
            if self.glove_drift is not None:
                r = self.glove_drift.push(r)
            label_free, measured = self._follow_wear(tg, r) if self.wear_normaliser is not None else (None, True)
            self._glove.append((tg, r, label_free, measured, self.glove_readers.push(r)))
            while self._glove and self._glove[0][0] < u[0] - _GLOVE_KEEP_S:
                self._glove.popleft()
        return self._advance()

    # What a glove sample changes is of two kinds.  The sample-driven state (drift tracker, wear
    # normaliser, re-donning detector) moves as the samples come; what the ticks read (the calibrator,
    # the label fit) changes at the first tick at or after the sample, through ``_wear_events``, so
    # that streaming and batch give the same poses however far the glove runs ahead of the ticks.

    def _glove_wear_found(self, t: float, began: float, why: str, found_by_normaliser: bool = False) -> None:
        """The glove was put on again at ``began`` s, found with the sample at ``t`` s by the re-donning
        detector or by the wear normaliser's jump test: the sample-driven stages start a new wear now,
        the calibrator and the label fit at the next tick (:meth:`_apply_wear_events`)."""
        if self.glove_drift is not None:
            self.glove_drift = DriftTracker(self.glove_model, self.glove_drift.settings)
        self.glove_readers.restart_drift()
        if found_by_normaliser and self.glove_wear is not None:
            self.glove_wear.restart_detector()
        elif self.wear_normaliser is not None and not found_by_normaliser:
            self.wear_normaliser.start_wear(t - began)
        self._wear_events.append((t, "new wear", (began, why)))

    def _follow_wear(self, t: float, readings) -> tuple:
        """The wear normaliser given the raw sample at ``t`` s: ``(its readings-only normalisation,
        whether it was measured on this wear)`` after it."""
        norm = self.wear_normaliser
        seen, wear, measured = len(norm.notes), norm.wear, norm.measured_on_wear
        norm.push(readings)
        for line in norm.notes[seen:]:
            self._issues.note(line, "glove wear")
        if norm.wear > wear:
            self._glove_wear_found(t, t - norm.settings.redon_s, norm.jump, found_by_normaliser=True)
        elif norm.measured_on_wear and not measured:
            self._wear_events.append((t, "measured", norm.normalisation))
        return norm.normalisation, norm.measured

    def _apply_wear_events(self, t: float) -> None:
        """The glove's wear events of the samples up to the tick ``t`` s, in their order."""
        while self._wear_events and self._wear_events[0][0] <= t + TIME_EPS_S:
            te, kind, payload = self._wear_events.popleft()
            if kind == "measured":
                # The readings-only normalisation's step to this wear's own is the wear the label fit
                # has learnt already, not drift to follow.
                if self.glove_wear is not None:
                    self.glove_wear.rebase(payload)
                continue
            began, why = payload
            self.glove_wears += 1
            self._issues.note(
                f"{te:.1f} s: glove re-donned (wear {self.glove_wears}): {why} since {began:.1f} s; "
                "the old wear's labels dropped, its calibration kept as the start",
                "glove re-donned",
            )
            self.self_calibration.new_glove_wear()
            if self.glove_wear is not None:
                self.glove_wear.new_wear(began)
            self.glove_readers.new_wear()  # the readers' choice; their drift started again with the sample
            self._scoring = [(obs, entry) for obs, entry in self._scoring if obs.time_s >= began]

    def _glove_reading(self, entry) -> tuple[np.ndarray, bool]:
        """A kept glove sample as the model reads it: ``(readings (S,) pF, settled)``.  A per-wear
        normalised model's: the wear's normalised readings mapped onto the training wears' median
        normalisation (NaN for a sensor the normalisation left out), through the label fit in effect
        now; settled is whether that normalisation was measured on the wear or fitted to its labels."""
        _, r, label_free, measured, _ = entry
        if label_free is None:
            return r, True
        ref = self._glove_reference
        wear = label_free if self.glove_wear is None else self.glove_wear.normalisation(label_free)
        fitted = self.glove_wear is not None and self.glove_wear.fitted
        return ref.midrange_pf + ref.range_pf * wear.apply(r), measured or fitted

    def push_imu(self, segment: str, timestamp, gyro, accel, mag) -> list[FusedPose]:
        """IMU samples of ``segment`` (``hand``, ``forearm``, ``upper_arm``): one or ``(k,)`` timestamps,
        gyro rad/s, accelerometer m/s², magnetometer uT (``(3,)`` or ``(k, 3)``).  An unknown segment or a
        wrong shape is a ``ValueError``; NaN, saturated, out-of-range or frozen samples are invalid
        (confidence 0 there)."""
        if segment not in self.imu.filters:
            raise ValueError(f"unknown IMU segment {segment!r}; expected one of {', '.join(SEGMENTS)}")
        name = f"imu/{segment}"
        t = check_times(timestamp, name)
        imu = check_imu(name, len(t), gyro, accel, mag)
        keep, u = self._admit(name, t)
        if keep.any():
            imu, u = imu[keep], u[keep]
            invalid, no_mag = self.admission.implausible_imu(name, u, imu)
            if invalid.any() or no_mag.any():
                imu[invalid, :2] = np.nan  # the AHRS skips such a sample (confidence 0 there)
                imu[no_mag, 2] = np.nan
            self.imu.filters[segment].push(u, imu[:, 0], imu[:, 1], imu[:, 2])
            if segment == "upper_arm":
                self.imu.take_upper_arm(u, imu[:, 0], imu[:, 1])
        return self._advance()

    def push_depth(self, timestamp: float, depth=None, pose=None) -> list[FusedPose]:
        """One depth frame (``depth (H, W)``, estimated here) or an already estimated ``pose`` (a
        :class:`~handfusion.sensors.depth.pose.DepthPose`).  Neither or both, or a wrong shape, is a
        ``ValueError``; a pose with non-finite or far-off joints is no hand, a non-finite confidence 0."""
        t = check_times(timestamp, "depth", single=True)
        if (depth is None) == (pose is None):
            raise ValueError("push_depth needs one depth frame (depth=) or one estimated pose (pose=)")
        if pose is not None:
            pose = check_depth_pose(pose, self.options.admission.depth_max_distance_mm)
            values = np.concatenate([pose.joints.reshape(-1), pose.confidence]) if pose.hand_found else None
        else:
            depth = check_numbers(depth, "depth frame", dtype=None)
            if depth.ndim != 2 or min(depth.shape) < 1:
                raise ValueError(f"depth frame must be (H, W), got shape {depth.shape}")
            if self.depth.intrinsics is None:
                raise ValueError("depth frames need the camera's intrinsics (Tracker(intrinsics=...)); or push estimated poses")
            values = depth.reshape(-1) if depth.any() else None
        keep, u = self._admit("depth", t)
        if keep[0]:
            if values is not None and self.admission.frozen("depth", values[None])[0]:
                self.depth.put(float(u[0]), DepthPose.not_found("frozen: the same frame again"))
            elif pose is None:
                self.depth.put_frame(float(u[0]), depth)  # estimated when its tick comes (depth_observations)
            else:
                self.depth.put(float(u[0]), pose)
        return self._advance()

    def finish(self) -> list[FusedPose]:
        """Fuse every remaining tick up to the newest sample (and estimate the depth frames after the last)."""
        out = self._advance(final=True)
        self.depth.estimate_pending(self.imu)
        return out

    def _advance(self, final: bool = False) -> list[FusedPose]:
        """The ticks now complete (``final``: every tick up to the newest sample)."""
        out = []
        if self._next_tick is None:
            return out
        hz = self.options.timing.output_hz
        while True:
            self._next_tick = self.admission.skip_gaps(self._next_tick, hz)
            t = self._next_tick / hz
            if t > self.admission.newest + TIME_EPS_S:
                break
            if not final and not self.admission.complete_until(t):
                break
            out.append(self._tick(t))
            self._next_tick += 1
        return out

    # ------------------------------------------------------------------ one tick

    def _tick(self, t: float) -> FusedPose:
        """The fused pose at the tick ``t`` s (module docstring, steps 1-5)."""
        self._apply_wear_events(t)
        self._consume_depth(t)
        cal = self.self_calibration
        if cal.due(t):
            self._score_glove_readers()
            entry = self._glove_entry(t)
            if self.glove_wear is not None and entry is not None and entry[2] is not None:
                seen = len(self.glove_wear.notes)
                self.glove_wear.calibrate(cal.model, entry[2], cal.calibrator.settings)
                for line in self.glove_wear.notes[seen:]:
                    self._issues.note(f"{t:.1f} s: {line}", "glove label wear")
            if cal.run(t):
                self.depth.forget_derived()  # derived under the hand shape before
        depth, moved, readings, glove, imu = self._observe(t)
        articulation = merge_articulation(depth, glove, self.options.noise, self.options.gates)
        last = self._last_out
        base_joints = self.self_calibration.base_joints
        hand = merge_global(
            depth,
            moved,
            imu,
            base_joints,
            None if last is None else last.rotation,
            None if last is None else last.wrist_mm,
            self.options.noise,
        )
        angles = np.where(np.isfinite(articulation.angles), articulation.angles, 0.0 if last is None else last.angles)
        refs = modality_refs(self.imu, t, imu, moved, hand.use_depth, articulation, glove is not None, depth is not None)
        vec, rot = self._handover(
            np.concatenate([hand.wrist_mm, angles]), hand.rotation, (depth is not None, glove is not None, imu is not None), refs
        )
        out = self._smoother(t, vec, rot, articulation.share[1])
        self._last_out = Output(out.wrist_mm.copy(), out.angles.copy(), out.rotation.copy(), out.quaternion)
        return self._pose(t, out, depth, moved, readings, glove, imu, articulation, hand)

    def _score_glove_readers(self) -> None:
        """The glove's readers scored on the labels since the last calibration tick, before the label fit
        and the calibrator learn them (:class:`~.glove_readers.GloveReaderChoice`)."""
        pending, self._scoring = self._scoring, []
        if pending:
            labels, conf = glove_labels([obs for obs, _ in pending], self.self_calibration.model)
            readings = [self._glove_reading(entry)[0] for _, entry in pending]
            self.glove_readers.score(self.self_calibration.calibrator, readings, [e[4] for _, e in pending], labels, conf)

    def _consume_depth(self, t: float) -> None:
        """Depth frames up to the tick: one consistent with the IMU chain anchors it; a confident one is also a label."""
        cal = self.self_calibration
        # Announced poses up to the next calibration tick share this calibration state (half a tick on: that tick's own).
        upto = cal.last_t + self.options.calibration.interval_s + 0.5 / self.options.timing.output_hz
        for obs in self.depth.consume(t, self.imu, cal.model, cal.base_joints, upto):
            if obs.consistent and obs.palm_confidence >= self.options.gates.anchor_confidence:
                if obs.is_label:
                    entry = self._glove_entry(obs.time_s)
                    cal.add_label(obs, None if entry is None else self._calibrator_reading(entry))
                    if self.glove_readers.choice is not None and entry is not None:
                        self._scoring.append((obs, entry))
                    if self.glove_wear is not None:
                        self.glove_wear.add_label(obs, obs.time_s)
                self.imu.anchor(obs.time_s, obs.rotation, obs.wrist_mm)

    def _observe(self, t: float):
        """Each modality at the tick: ``(depth observation, it moved to t, glove readings, calibrated glove
        prediction, anchored IMU pose)``, None where one is not there."""
        depth = self.depth.current
        if depth is not None and not t - depth.time_s <= self.options.timing.depth_max_age_s + TIME_EPS_S:
            depth = None
        entry = self._glove_entry(t)
        readings, settled = self._glove_reading(entry) if entry is not None else (None, True)
        glove = None
        if readings is not None:
            glove = self.glove_readers.estimate(self.self_calibration.calibrator, readings, settled, entry[1], entry[4])
        if glove is not None and not glove.sensor_ok.any():
            glove = None  # every sensor missing, dead or saturated: the model's prior is no measurement
        imu = self.imu.pose(t)
        moved = moved_to(t, depth, imu, self.imu, self.options.propagate_depth) if depth is not None else None
        return depth, moved, readings, glove, imu

    def _calibrator_reading(self, entry) -> np.ndarray:
        """A kept glove sample as the calibrator's model reads it: the raw companion's drift-corrected
        readings where it calibrates that, else as the glove model reads them."""
        return entry[4] if self.glove_readers.calibrates_fallback else self._glove_reading(entry)[0]

    def _glove_entry(self, t: float):
        """The latest kept glove sample at or before ``t`` (None if none recent enough)."""
        for entry in reversed(self._glove):
            if entry[0] <= t + TIME_EPS_S:
                return entry if t - entry[0] <= self.options.timing.glove_max_age_s else None
        return None

    def _pose(self, t, out, depth, moved, readings, glove, imu, articulation, hand) -> FusedPose:
        """The :class:`FusedPose` of the smoothed hand ``out``: DOFs, joints, confidences, shares."""
        cal, rot = self.self_calibration, out.rotation
        dofs = np.zeros(cv.N_DOF)
        dofs[:3] = out.wrist_mm
        dofs[3:6] = rotvec_from_quaternion(out.quaternion)
        dofs[cv.ARTICULATION] = out.angles
        joints = self._joints(t, dofs, rot, out.wrist_mm, depth, moved, articulation.share[0], cal.model, cal.base_joints)
        dof_conf = np.zeros(cv.N_DOF)
        art_conf, global_conf, sigma_rot, has_angles = self._confidences(
            articulation.sigma, hand.rotation_sigma_rad, hand.wrist_sigma_mm, self._handover.offset
        )
        dof_conf[cv.ARTICULATION] = art_conf
        dof_conf[:6] = global_conf
        dofs[cv.WRIST_DOFS], sigma_wrist_angles = self._wrist_angles(t, rot, sigma_rot, self._handover.decay, self.imu, cal.model)
        dof_conf[cv.WRIST_DOFS] = confidence_from_sigma(sigma_wrist_angles)  # 0 at an infinite sigma
        shares = modality_shares(articulation.share, hand.shares, has_angles)
        methods = {}
        if self.options.keep_modalities:
            methods = modality_poses(t, self.imu, depth, readings, glove, imu, dofs, joints, self.glove_model, cal.model)
        depth_conf = depth.joint_confidence.copy() if depth is not None else np.zeros(cv.N_HD_JOINTS)
        return FusedPose(t, dofs, joints, dof_conf, joint_confidence(dof_conf, global_conf), shares, depth_conf, methods)
