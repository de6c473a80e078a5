"""How the tracker fuses: :class:`TrackerOptions`, a frozen value of frozen option groups (s, mm, rad, Hz).

Each group is checked when made; a bad value is a ``ValueError`` naming the field
(``TrackerOptions.timing.output_hz must be a positive number, got 0``).  Change one field with
:func:`dataclasses.replace` on its group::

    options = TrackerOptions(imu=ImuOptions(init_s=3.0), calibration=CalibrationOptions(imu_refit_s=2.0))
    faster = dataclasses.replace(options, timing=dataclasses.replace(options.timing, output_hz=30.0))

The defaults are the measured ones of ``docs/fusion.md``.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, fields

from ..wearable import STANDARD_GRAVITY
from .filters import OneEuroSettings

#: How the tracker may calibrate the glove (:attr:`CalibrationOptions.glove`).
GLOVE_CALIBRATION = ("affine", "full", "off")


class _Checked:
    """Checks shared by the option groups; ``_PATH`` is where a group sits, for the error messages."""

    _PATH = "TrackerOptions"

    def _fail(self, name: str, what: str):
        raise ValueError(f"{self._PATH}.{name} must be {what}, got {getattr(self, name)!r}")

    def _positive(self, *names: str) -> None:
        for name in names:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (math.isfinite(value) and value > 0):
                self._fail(name, "a positive number")

    def _non_negative(self, *names: str) -> None:
        for name in names:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (math.isfinite(value) and value >= 0):
                self._fail(name, "a non-negative number")

    def _fraction(self, *names: str) -> None:
        for name in names:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 <= value <= 1.0:
                self._fail(name, "a number in [0, 1]")

    def _count(self, name: str, least: int = 1) -> None:
        value = getattr(self, name)
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < least:
            self._fail(name, f"an integer >= {least}")

    def _flag(self, *names: str) -> None:
        for name in names:
            if not isinstance(getattr(self, name), bool):
                self._fail(name, "True or False")


@dataclass(frozen=True)
class TimingOptions(_Checked):
    """When ticks are made and which samples they may use.

    Attributes:
        output_hz: output ticks per second.
        stale_s: a tick waits at most this long (in the other streams' data) for a silent stream.
        depth_max_age_s, glove_max_age_s: an older sample is not used at a tick.
        glove_hz, depth_hz, imu_hz: the nominal rates of streams whose rate the tracker is not told
            (the reference devices': a 60 Hz glove, a 30 Hz camera, 100 Hz IMUs).
    """

    _PATH = "TrackerOptions.timing"
    output_hz: float = 60.0
    stale_s: float = 0.1
    depth_max_age_s: float = 0.05
    glove_max_age_s: float = 0.05
    glove_hz: float = 60.0
    depth_hz: float = 30.0
    imu_hz: float = 100.0

    def __post_init__(self):
        self._positive(*(f.name for f in fields(self)))


@dataclass(frozen=True)
class AdmissionOptions(_Checked):
    """Which samples are taken (``docs/fusion.md``, "Sensor trouble").

    Attributes:
        max_lead_s, resync_s: sensor clocks: a stream whose timestamps leap more than ``max_lead_s``
            ahead of every other stream, or fall back behind its own, is out of line; once its out-of-line
            samples span ``resync_s`` of its own clock while the other streams go on, its clock is
            re-synchronised to theirs.
        max_gap_s: a silence of every stream longer than this is not filled with ticks: they resume with
            the first sample after it.
        frozen_samples: this many bit-identical samples in a row are a frozen sensor (treated as missing).
        imu_gyro_range_rad_s, imu_accel_range_m_s2, imu_mag_range_ut: the IMUs' full scale; a reading at
            or beyond it (saturated, or garbage) makes the sample invalid (the magnetometer: unused).
        imu_max_angular_accel_rad_s2: a gyro step between two samples beyond this (per their interval)
            makes the sample invalid; so does being within ``imu_trouble_s`` after an invalid one.
        depth_max_distance_mm, depth_max_palm_rms_mm: a depth hand with a joint further than this from
            the camera, or whose palm joints fit no rigid palm within this RMS, is not a hand.
    """

    _PATH = "TrackerOptions.admission"
    max_lead_s: float = 0.15
    resync_s: float = 0.5
    max_gap_s: float = 1.0
    frozen_samples: int = 3
    imu_gyro_range_rad_s: float = math.radians(2000.0)
    imu_accel_range_m_s2: float = 16.0 * STANDARD_GRAVITY
    imu_mag_range_ut: float = 4900.0
    imu_max_angular_accel_rad_s2: float = 1000.0
    imu_trouble_s: float = 0.2
    depth_max_distance_mm: float = 3000.0
    depth_max_palm_rms_mm: float = 25.0

    def __post_init__(self):
        self._positive(*(f.name for f in fields(self) if f.name != "frozen_samples"))
        self._count("frozen_samples", 2)


@dataclass(frozen=True)
class NoiseOptions(_Checked):
    """Each modality's predicted error (at confidence 1), what the merges weigh by.

    Attributes:
        depth_angle_sigma_rad: a depth-derived angle.
        depth_rotation_sigma_rad, depth_wrist_sigma_mm: the rigid palm fitted to the depth joints.
        depth_joint_sigma_mm, fused_joint_sigma_mm: a depth joint (divided by its confidence) and a rebuilt
            one, in the per-joint merge (``joint_merge``).
        imu_rotation_sigma_rad, imu_wrist_sigma_mm: the calibrated, freshly anchored IMU chain;
            ``imu_drift_*_per_s`` is added per second since the last confident depth frame, and
            ``uncalibrated_imu_factor`` multiplies both before the first arm calibration.
        inconsistent_depth_factor: multiplies the angles' errors of a depth frame the IMU chain's gate
            rejected (its palm is doubtful, so are angles measured from it).
        unsettled_glove_factor: multiplies the glove's errors while a glove model on per-wear
            normalised readings reads the wear through a normalisation not measured on it (the first
            seconds of a session, or of a re-donned wear) and not fitted to its labels.
    """

    _PATH = "TrackerOptions.noise"
    depth_angle_sigma_rad: float = math.radians(8.0)
    depth_rotation_sigma_rad: float = math.radians(9.0)
    depth_wrist_sigma_mm: float = 8.0
    depth_joint_sigma_mm: float = 9.0
    fused_joint_sigma_mm: float = 10.0
    imu_rotation_sigma_rad: float = math.radians(2.0)
    imu_wrist_sigma_mm: float = 6.0
    imu_drift_rad_per_s: float = math.radians(0.2)
    imu_drift_mm_per_s: float = 1.5
    uncalibrated_imu_factor: float = 4.0
    inconsistent_depth_factor: float = 3.0
    unsettled_glove_factor: float = 3.0

    def __post_init__(self):
        self._positive(*(f.name for f in fields(self) if not f.name.startswith("imu_drift")))
        self._non_negative("imu_drift_rad_per_s", "imu_drift_mm_per_s")


@dataclass(frozen=True)
class GateOptions(_Checked):
    """Which depth frames count, and for what.

    Attributes:
        gate_sigmas: a depth hand frame further than this many joint sigmas from the calibrated IMU
            chain's prediction is not used for the global pose nor as a label, and its angles' errors
            are multiplied by ``noise.inconsistent_depth_factor``.
        dof_gate_sigmas: a depth angle further from the glove's than this many joint sigmas has its
            error inflated in proportion (:func:`~.merge.gated_sigma`): it is outvoted, not averaged
            in.  0: the plain merge (``docs/fusion.md``, step 3).  The joint merge is not gated: the
            rebuilt joints carry the hand-over offset, and a camera coming back would be outvoted by it.
        label_confidence: a depth frame whose palm joints are all at least this confident is a
            calibration label; ``anchor_confidence``: one at least this confident anchors the IMU wrist.
    """

    _PATH = "TrackerOptions.gates"
    gate_sigmas: float = 5.0
    dof_gate_sigmas: float = 1.5
    label_confidence: float = 0.8
    anchor_confidence: float = 0.5

    def __post_init__(self):
        self._positive("gate_sigmas")
        self._non_negative("dof_gate_sigmas")
        self._fraction("label_confidence", "anchor_confidence")


@dataclass(frozen=True)
class ImuOptions(_Checked):
    """The IMU chain.

    Attributes:
        init_s: seconds of IMU data the causal AHRS gathers before its first output.
        anchor_s: seconds of confident depth frames averaged for the IMU anchor (the wrist offset
            always; the rotation offset only before the arm is calibrated, or with ``anchor_rotation``).
        track_shoulder: the shoulder the chain hangs from is tracked from the upper-arm IMU's
            acceleration and the depth frames (:mod:`~handfusion.sensors.imu.shoulder`), not held where
            the arm calibration put it.
    """

    _PATH = "TrackerOptions.imu"
    init_s: float = 10.0
    anchor_s: float = 1.0
    anchor_rotation: bool = False
    track_shoulder: bool = True

    def __post_init__(self):
        self._positive("init_s", "anchor_s")
        self._flag("anchor_rotation")
        self._flag("track_shoulder")


@dataclass(frozen=True)
class CalibrationOptions(_Checked):
    """The self-calibration's schedule.

    Attributes:
        interval_s: how often the gathered labels update the glove calibrator and the shape.
        glove: ``"full"`` (per-sensor gain and offset and the model's last layer), ``"affine"`` (gain and
            offset only, under a strong prior: what a new wearing changes) or ``"off"``.  The last layer
            learns the labels' bias too, so ``full`` needs good depth joints: with the refined depth poses
            it beats ``affine`` in every period (worst Table 2 median out of view 0.052 against 0.071 rad);
            with the votes alone it was worse.
        glove_refit_frames: accepted labels between two refits of the glove mapping.
        glove_drift: whether the glove readings are drift-corrected (:class:`~..sensors.glove.drift.DriftTracker`)
            before the calibrator learns from them and the glove model reads them.
        imu_refit_s, imu_refit_max_s: the IMU arm chain is refitted after ``imu_refit_s``, then at
            doubling intervals up to ``imu_refit_max_s``, on at most ``imu_max_labels`` labels spread
            over the last ``imu_label_window_s``; where the fit found the shoulder moving with the arm's
            posture (a swaying trunk), up to ``imu_refit_trunk_s`` (its posture model gains from each new label).
        background: the glove refit and the arm calibration run in a worker process (on a thread where
            there is none) and take effect six calibration ticks later (False: in the tick, which then
            waits for them, up to half a second on a 2-core machine).
        glove_redon: whether a re-donning of the glove is told from its sensors' cross-pattern
            (:class:`~.glove_wear.RedonDetector`; with a per-wear normalised glove model, a jump of
            most sensors is taken for one either way). A new wear, however found: the
            calibrator's labels of the old wear are dropped (its mapping kept as where the new one
            starts), the label fit, the drift tracker and the wear normaliser start again, a line
            goes to the notes.
        glove_label_wear: with a glove model on per-wear normalised readings that carries a sensor
            response, whether the wear's normalisation is fitted to the camera's labels where that beats
            the readings alone (:class:`~.glove_wear.LabelWearFit`); the calibrator (``glove``) is then
            off: on top of the normalisation it made the glove worse in every period measured.
    """

    _PATH = "TrackerOptions.calibration"
    interval_s: float = 1.0
    glove: str = "full"
    glove_refit_frames: int = 300
    glove_drift: bool = True
    imu_refit_s: float = 5.0
    imu_refit_max_s: float = 30.0
    imu_refit_trunk_s: float = 10.0
    imu_max_labels: int = 600
    imu_label_window_s: float = 90.0
    background: bool = True
    glove_redon: bool = True
    glove_label_wear: bool = True

    def __post_init__(self):
        if self.glove not in GLOVE_CALIBRATION:
            self._fail("glove", f"one of {GLOVE_CALIBRATION}")
        self._positive("interval_s", "imu_refit_s", "imu_refit_max_s", "imu_refit_trunk_s", "imu_label_window_s")
        self._count("glove_refit_frames")
        self._count("imu_max_labels")
        self._flag("glove_drift", "background", "glove_redon", "glove_label_wear")


@dataclass(frozen=True)
class SmoothingOptions(_Checked):
    """The hand-over and the temporal filters.

    Attributes:
        handover_s: time constant over which a hand-over step is spread.
        filter: the One-Euro filter's settings (``beta`` per rad/s).
        position_beta: the positions' ``beta`` (per mm/s): 0.01 raises the cut-off to 22 Hz at 1.2 m/s,
            where 0.002 lagged a hand leaving the view by 15 mm.
        glove_angle_beta: the angles' ``beta`` (per rad/s) in proportion to the glove's share of each:
            the glove's angles are smooth, so their cut-off may open with speed (15: 40 Hz at 2 rad/s);
            depth-derived angles keep ``filter.beta``, their frame-to-frame noise would read as speed.
        joint_merge_cutoff_hz: the low-pass of the rebuilt joints' pull towards the depth joints (a depth
            frame's noise made the output jitter otherwise, and the pull comes and goes smoothly with the camera).
    """

    _PATH = "TrackerOptions.smoothing"
    handover_s: float = 0.1
    filter: OneEuroSettings = OneEuroSettings()
    position_beta: float = 0.01
    glove_angle_beta: float = 15.0
    joint_merge_cutoff_hz: float = 3.0

    def __post_init__(self):
        self._positive("handover_s", "joint_merge_cutoff_hz")
        self._non_negative("position_beta", "glove_angle_beta")
        if not isinstance(self.filter, OneEuroSettings):
            self._fail("filter", "a OneEuroSettings")


@dataclass(frozen=True)
class TrackerOptions(_Checked):
    """How the tracker fuses: the option groups, and what it does at all.

    Attributes:
        timing, admission, noise, gates, imu, calibration, smoothing: the groups (each documented).
        perpendicular: use Eq. (5)-(6) (depth joints' off-plane parts) in the reconstruction.
        joint_merge: merge the rebuilt joints with the depth joints, per joint by inverse variance
            (``noise.depth_joint_sigma_mm / confidence`` against ``noise.fused_joint_sigma_mm``).
        propagate_depth: move the depth hand from its frame's time to the tick by the IMU chain's
            motion in between (a 30 Hz frame is up to ``timing.depth_max_age_s`` old at a tick: 60 mm
            at the 1.2 m/s of a hand leaving the view).
        keep_modalities: also report each modality's own pose (for evaluation).
        search_every: while the camera has lost the hand, only every this many depth frames is
            searched (10 Hz at 30 Hz; a search from scratch costs two or three network passes).
    """

    timing: TimingOptions = field(default_factory=TimingOptions)
    admission: AdmissionOptions = field(default_factory=AdmissionOptions)
    noise: NoiseOptions = field(default_factory=NoiseOptions)
    gates: GateOptions = field(default_factory=GateOptions)
    imu: ImuOptions = field(default_factory=ImuOptions)
    calibration: CalibrationOptions = field(default_factory=CalibrationOptions)
    smoothing: SmoothingOptions = field(default_factory=SmoothingOptions)
    perpendicular: bool = True
    joint_merge: bool = True
    propagate_depth: bool = True
    keep_modalities: bool = True
    search_every: int = 3

    def __post_init__(self):
        groups = {
            "timing": TimingOptions,
            "admission": AdmissionOptions,
            "noise": NoiseOptions,
            "gates": GateOptions,
            "imu": ImuOptions,
            "calibration": CalibrationOptions,
            "smoothing": SmoothingOptions,
        }
        for name, kind in groups.items():
            if not isinstance(getattr(self, name), kind):
                self._fail(name, f"a {kind.__name__}")
        self._flag("perpendicular", "joint_merge", "propagate_depth", "keep_modalities")
        self._count("search_every")
