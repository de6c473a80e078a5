"""A whole simulated session: glove, three IMUs and a depth camera with exact ground truth, written
incrementally to one recording.

The embedded default of handfusion: with no hardware it produces what the real wearable would,
seeded and reproducible.  Each sensor samples the same :class:`~.session_motion.SessionMotion` at
its own rate; the recording is written second by second in time order, so a session cut short
keeps everything up to its last flushed second.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from .. import conventions as cv
from ..camera import CameraIntrinsics
from ..hand.kinematics import forward_kinematics
from ..hand.mapping import palm_centre
from ..hand.rotations import quaternion_from_matrix
from ..io.recording.schema import StreamSpec
from ..io.recording.writer import RecordingWriter
from ..wearable import DEFAULT_PLACEMENTS, GRAVITY_CAMERA
from .depth import DepthNoise, Occluder, capture, joint_visibility, render
from .glove.simulator import GloveSimulator
from .glove.wear import GloveWear
from .imu import EARTH_FIELD_CAMERA, MAGNET_KINDS, ImuErrors, ImuNoise, MagneticDisturbance, simulate_placement
from .recorded_motion import load_motion, marker_roles
from .scenarios import DEFAULT_SCENARIO, PERIOD_KINDS, Scenario
from .session_motion import SessionMotion
from .users import User

#: How much forearm beyond the wrist centres the camera sees (mm).
FOREARM_LENGTH_MM = 260.0
#: Seconds of every stream simulated and written together.
WRITE_BLOCK_S = 1.0
#: A phone or metal object held in the hand disturbs the hand IMU's magnetometer (uT, world).
HELD_OBJECT_FIELD_UT = (25.0, -15.0, 10.0)


@dataclass(frozen=True)
class SessionConfig:
    """What to simulate.  Rates in Hz, durations in seconds."""

    duration_s: float = 60.0
    scenario: Scenario | None = None  # the mixed scenario over the duration when None
    seed: int = 0
    user: int = 0
    side: str = "right"
    glove_hz: float = 60.0
    imu_hz: float = 100.0
    depth_hz: float = 30.0
    intrinsics: CameraIntrinsics = field(default_factory=CameraIntrinsics.sr300_like)
    depth_noise: DepthNoise = field(default_factory=DepthNoise)
    glove: GloveSimulator = field(default_factory=GloveSimulator)
    imu_noise: ImuNoise = field(default_factory=ImuNoise)
    #: Times (s) the glove is taken off and put on again: each starts a fresh wear (gains, offsets,
    #: where the sensors sit, warm-up and drift anew).
    glove_redon_s: tuple[float, ...] = ()
    motion_file: str | None = None  # a Qualisys TSV of real motion (sim.recorded_motion); None: synthetic
    motion_shoulder: str = "recorded"  # with motion_file: recorded_motion.SHOULDER_MODES
    #: Magnets near the hand IMU through the whole session, shaped like BROAD's magnet trials
    #: (``sim.imu.MAGNET_KINDS``: "attached" rides on the IMU, "stationary" sits in the room; at least
    #: one event); None: none.
    magnet: str | None = None

    def __post_init__(self):
        cv.check_side(self.side)
        if not self.duration_s > 0:
            raise ValueError(f"duration must be positive, got {self.duration_s} s")
        if self.magnet is not None and self.magnet not in MAGNET_KINDS:
            raise ValueError(f"magnet must be one of {sorted(MAGNET_KINDS)} or None, got {self.magnet!r}")
        if self.scenario is None:
            object.__setattr__(self, "scenario", Scenario.from_name(DEFAULT_SCENARIO, self.duration_s))
        elif abs(self.scenario.duration_s - self.duration_s) > 1e-9:
            object.__setattr__(self, "duration_s", self.scenario.duration_s)
        # (after the scenario: it sets the duration)
        redon = tuple(float(t) for t in self.glove_redon_s)
        if any(not 0 < t < self.duration_s for t in redon) or list(redon) != sorted(set(redon)):
            raise ValueError(f"glove_redon_s must be increasing times within the session, got {self.glove_redon_s}")
        object.__setattr__(self, "glove_redon_s", redon)


def _times(duration_s: float, rate_hz: float) -> np.ndarray:
    return np.arange(int(np.floor(duration_s * rate_hz + 1e-9))) / rate_hz


def stream_specs(config: SessionConfig) -> list[StreamSpec]:
    """The streams of a simulated session (see ``docs/recording.md``)."""
    h, w = config.intrinsics.shape
    n_sensors = len(config.glove.layout.sensors)
    imu = {"gyro": ("float32", (3,)), "accel": ("float32", (3,)), "mag": ("float32", (3,))}
    imu_units = {"gyro": "rad/s", "accel": "m/s^2", "mag": "uT"}
    n_imu = len(DEFAULT_PLACEMENTS)
    return [
        StreamSpec("glove", {"readings": ("float32", (n_sensors,))}, config.glove_hz, {"readings": "pF"}),
        *[StreamSpec(f"imu/{p.segment}", imu, config.imu_hz, imu_units) for p in DEFAULT_PLACEMENTS],
        StreamSpec("depth", {"depth": ("uint16", (h, w))}, config.depth_hz, {"depth": "depth_unit"}),
        StreamSpec(
            "truth/glove",
            {
                "dofs": ("float64", (cv.N_DOF,)),
                "joints": ("float64", (cv.N_HD_JOINTS, 3)),
                "centres": ("float64", (len(cv.HG_CENTRES), 3)),
            },
            config.glove_hz,
            {"dofs": "mm|rad", "joints": "mm", "centres": "mm"},
        ),
        StreamSpec(
            "truth/imu",
            {
                "dofs": ("float64", (cv.N_DOF,)),
                "orientation_wxyz": ("float64", (n_imu, 4)),
                "position": ("float64", (n_imu, 3)),
            },
            config.imu_hz,
            {"dofs": "mm|rad", "orientation_wxyz": "sensor-to-camera quaternion, wxyz", "position": "mm"},
        ),
        StreamSpec(
            "truth/depth",
            {
                "dofs": ("float64", (cv.N_DOF,)),
                "joints": ("float64", (cv.N_HD_JOINTS, 3)),
                "centres": ("float64", (len(cv.HG_CENTRES), 3)),
                "visibility": ("bool", (cv.N_HD_JOINTS,)),
                "period": ("uint8", (1,)),
            },
            config.depth_hz,
            {"dofs": "mm|rad", "joints": "mm", "centres": "mm", "period": "index into scenario period kinds"},
        ),
    ]


def scene_occluders(t: float, kin_centres: np.ndarray, hand_rotation: np.ndarray, scenario: Scenario, model) -> list[Occluder]:
    """The objects between the camera and the hand at time ``t`` s (camera frame, mm)."""
    occluders = []
    c = dict(zip(model.centre_names, kin_centres))
    palm = palm_centre(kin_centres, hand_rotation, c["palm_back"], model)
    w_partial = float(scenario.weight(t, "partly_occluded"))
    if w_partial > 0:
        # A ball in front of the index and middle fingers, slid in from the side.
        target = 0.5 * (c["index_middle"] + c["middle_middle"])
        centre = target * (1.0 - 70.0 / np.linalg.norm(target)) + [(1.0 - w_partial) * 220.0, 0.0, 0.0]
        occluders.append(Occluder.sphere(centre, 30.0))
    w_full = float(scenario.weight(t, "fully_occluded"))
    if w_full > 0:
        # A board held between the camera and the hand.
        centre = palm * (1.0 - 140.0 / np.linalg.norm(palm)) + [(1.0 - w_full) * 420.0, 0.0, 0.0]
        occluders.append(Occluder.box(centre, (95.0, 120.0, 4.0)))
    if float(scenario.weight(t, "holding_object")) > 0.5:
        # A ball in the closed hand, on the palm side.
        radius = 0.2 * np.linalg.norm(c["middle_top"] - c["palm_back"])
        occluders.append(Occluder.sphere(palm + hand_rotation[:, 2] * (radius + 12.0), radius))
    return occluders


def _rngs(seed: int) -> dict:
    names = ("motion", "glove_wear", "glove", "imu_mounting", "imu", "depth", "magnet")  # new streams go last
    children = np.random.SeedSequence([seed, 0x5E55]).spawn(len(names))
    return {name: np.random.default_rng(child) for name, child in zip(names, children)}


def metadata(config: SessionConfig, user: User, wear: GloveWear, mountings: dict, imu_errors: dict, hand_disturbance=()) -> dict:
    """Session metadata: devices, units, user, scenario, and the simulator's hidden truth."""
    return {
        "kind": "simulated session",
        "handfusion_version": __version__,
        "seed": config.seed,
        "duration_s": config.duration_s,
        "units": {"length": "mm", "angle": "rad", "time": "s", "glove": "pF", "gyro": "rad/s", "accel": "m/s^2", "mag": "uT"},
        "camera": {**asdict(config.intrinsics), "frame": "x right, y down, z forward"},
        "glove": {
            "sensor_layout": config.glove.layout.to_dict(),
            "rate_hz": config.glove_hz,
            **({"redon_s": list(config.glove_redon_s)} if config.glove_redon_s else {}),
        },
        "imus": {"rate_hz": config.imu_hz, "placements": [p.to_dict() for p in DEFAULT_PLACEMENTS]},
        "hand": {"side": user.side, "dof_names": list(cv.DOF_NAMES[: cv.N_DOF]), "joint_names": list(cv.HD_JOINTS)},
        "user": user.to_dict(),
        "scenario": {**config.scenario.to_dict(), "period_kinds": list(PERIOD_KINDS)},
        "truth": {
            "glove_wear": wear.to_dict(),
            "imu_mounting_rotation": {name: m.tolist() for name, m in mountings.items()},
            "glove_simulator": config.glove.to_dict(),
            "imu_noise": config.imu_noise.to_dict(),
            "imu_errors": {name: e.to_dict() for name, e in imu_errors.items()},
            **(
                {"magnet": config.magnet, "hand_magnetic_disturbances": [asdict(d) for d in hand_disturbance]}
                if config.magnet is not None
                else {}
            ),
        },
    }


def simulate_session(config: SessionConfig, path, progress: bool = False, flush_interval_s: float = 0.5) -> Path:
    """Simulate ``config`` and write it to the recording ``path``; returns the path.

    ``flush_interval_s`` goes to the :class:`RecordingWriter`; its wall-clock flushes make the
    chunking (not the content) depend on speed, so a very long interval gives identical bytes.
    """
    path = Path(path)
    rngs = _rngs(config.seed)
    scenario = config.scenario
    gravity, earth_field = GRAVITY_CAMERA, EARTH_FIELD_CAMERA
    if config.motion_file is None:
        user = User.from_index(config.user, config.side)
        motion = SessionMotion.draw(user, scenario, rngs["motion"])
    else:  # real motion; what its markers leave open is drawn as for a synthetic session
        roles = marker_roles(config.motion_file, config.side)
        synthetic = SessionMotion.draw(User.from_index(config.user, roles["side"]), scenario, rngs["motion"])
        motion = load_motion(config.motion_file, synthetic, roles, config.motion_shoulder)
        user, gravity, earth_field = motion.user, motion.gravity, motion.earth_field_ut
    model = user.hand_model()
    wear = GloveWear.sample(rngs["glove_wear"], n_sensors=len(config.glove.layout.sensors))
    mountings = {p.name: p.worn_mounting(rngs["imu_mounting"]) for p in DEFAULT_PLACEMENTS}

    # Glove and IMUs: cheap, and their noise processes (drift, bias walks) span the session.
    t_glove = _times(config.duration_s, config.glove_hz)
    glove_motion = motion.sample(t_glove, model)
    glove_kin = forward_kinematics(glove_motion.dofs, model)
    readings = _glove_readings(config, glove_motion.dofs, model, wear, rngs, t_glove)

    t_imu = _times(config.duration_s, config.imu_hz)
    imu_motion = motion.sample(t_imu, model)
    imu_kin = forward_kinematics(imu_motion.dofs, model)
    segments = {
        "hand": (imu_kin.rotations[:, cv.HAND], imu_kin.translations[:, cv.HAND]),
        "forearm": (imu_kin.rotations[:, cv.FOREARM], imu_kin.translations[:, cv.FOREARM]),
        "upper_arm": (imu_motion.arm.upper_arm_rotation, imu_motion.arm.elbow),
    }
    holding = [p for p in scenario.periods if p.kind == "holding_object"]
    hand_disturbance = [MagneticDisturbance(p.start_s, p.end_s, HELD_OBJECT_FIELD_UT) for p in holding]
    if config.magnet is not None:
        hand_disturbance += MAGNET_KINDS[config.magnet].draw(rngs["magnet"], config.duration_s, minimum=1)
    imu_samples, imu_errors, imu_truth_rot, imu_truth_pos = {}, {}, [], []
    for placement in DEFAULT_PLACEMENTS:  # three IMUs
        rot, origin = segments[placement.segment]
        disturbance = hand_disturbance if placement.segment == "hand" else None
        # Drawn first, as simulate_imu would, so that the truth can record them.
        imu_errors[placement.name] = ImuErrors.sample(rngs["imu"], config.imu_noise)
        imu_samples[placement.segment] = simulate_placement(
            placement,
            t_imu,
            rot,
            origin,
            rngs["imu"],
            mounting=mountings[placement.name],
            noise=config.imu_noise,
            disturbance=disturbance,
            errors=imu_errors[placement.name],
            world_gravity=gravity,
            magnetic_field=earth_field,
        )
        imu_truth_rot.append(quaternion_from_matrix(rot @ mountings[placement.name]))
        imu_truth_pos.append(placement.sensor_positions(rot, origin))
    imu_truth_rot = np.stack(imu_truth_rot, axis=1)
    imu_truth_pos = np.stack(imu_truth_pos, axis=1)

    t_depth = _times(config.duration_s, config.depth_hz)
    n_blocks = int(np.ceil(config.duration_s / WRITE_BLOCK_S))
    blocks = range(n_blocks)
    if progress:
        from tqdm import tqdm

        blocks = tqdm(blocks, desc=f"simulating {path.name}", unit="s", leave=False)
    meta = metadata(config, user, wear, mountings, imu_errors, hand_disturbance)
    if config.motion_file is not None:
        meta["motion"] = {
            "kind": "recorded",
            "file": motion.source,
            "side": motion.side,
            "shoulder": motion.shoulder,
            "gravity_m_s2": motion.gravity.tolist(),
            "earth_field_ut": motion.earth_field_ut.tolist(),
            "bridged_gaps": [{"marker": g.marker, "start_s": g.start_s, "duration_s": g.duration_s} for g in motion.gaps],
        }
    with RecordingWriter(path, meta, stream_specs(config), flush_interval_s) as writer:
        for b in blocks:  # second by second, in time order
            lo, hi = b * WRITE_BLOCK_S, (b + 1) * WRITE_BLOCK_S
            g = (t_glove >= lo) & (t_glove < hi)
            writer.write("glove", t_glove[g], readings=readings[g])
            writer.write(
                "truth/glove", t_glove[g], dofs=glove_motion.dofs[g], joints=glove_kin.joints[g], centres=glove_kin.centres[g]
            )
            i = (t_imu >= lo) & (t_imu < hi)
            for segment, s in imu_samples.items():
                writer.write(f"imu/{segment}", t_imu[i], gyro=s.gyro[i], accel=s.accel[i], mag=s.mag[i])
            writer.write(
                "truth/imu", t_imu[i], dofs=imu_motion.dofs[i], orientation_wxyz=imu_truth_rot[i], position=imu_truth_pos[i]
            )
            t = t_depth[(t_depth >= lo) & (t_depth < hi)]
            if len(t):
                _write_depth(writer, t, motion, model, config, rngs["depth"])
    return path


def _glove_readings(config: SessionConfig, dofs, model, wear: GloveWear, rngs: dict, t) -> np.ndarray:
    """``(n, S)`` pF: the first wear until the first re-donning, then a fresh wear each time."""
    starts = [0.0, *config.glove_redon_s]
    if len(starts) == 1:
        return config.glove.readings(dofs, model, wear, rngs["glove"], t)
    out = np.empty((len(t), len(config.glove.layout.sensors)), np.float32)
    for k, start in enumerate(starts):  # wears, each vectorised over its frames
        rows = (t >= start) & (t < (starts[k + 1] if k + 1 < len(starts) else np.inf))
        if k > 0:
            wear = GloveWear.sample(rngs["glove_wear"], n_sensors=out.shape[1], donned_s=start)
        if rows.any():
            out[rows] = config.glove.readings(dofs[rows], model, wear, rngs["glove"], t[rows])
    return out


def _write_depth(writer: RecordingWriter, t: np.ndarray, motion: SessionMotion, model, config: SessionConfig, rng) -> None:
    sample = motion.sample(t, model)
    kin = forward_kinematics(sample.dofs, model)
    hand_rot = kin.rotations[:, cv.HAND]
    exact = np.empty((len(t),) + config.intrinsics.shape, np.float32)
    visibility = np.empty((len(t), cv.N_HD_JOINTS), bool)
    for k in range(len(t)):  # frames: each one a full ray cast with its own occluders
        occ = scene_occluders(t[k], kin.centres[k], hand_rot[k], config.scenario, model)
        result = render(kin.centres[k], model, config.intrinsics, occ, FOREARM_LENGTH_MM)
        exact[k] = result.depth_mm
        visibility[k] = joint_visibility(kin.centres[k], model, config.intrinsics, result=result)
    depth = capture(exact, config.intrinsics, rng, config.depth_noise)
    period = config.scenario.kind_index(t).astype(np.uint8)[:, None]
    writer.write("depth", t, depth=depth)
    writer.write("truth/depth", t, dofs=sample.dofs, joints=kin.joints, centres=kin.centres, visibility=visibility, period=period)
