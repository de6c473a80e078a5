"""``handfusion evaluate``: every modality and the fused pose against a simulated session's truth.

Methods (:data:`~handfusion.fusion.poses.METHODS`): ``depth`` (the depth estimator alone),
``glove`` (the shipped glove model, uncalibrated), ``glove_calibrated`` (calibrated online from the
camera), ``glove_imu`` (calibrated glove angles on the anchored IMU arm chain) and ``fused``.
Each is scored per scenario (the period kinds of :data:`~handfusion.sim.scenarios.PERIOD_KINDS`)
on the output ticks where it gave an output: MPJPE absolute, root-relative and Procrustes-aligned,
the PCK curve's AUC over 0–50 mm, and per-joint angle errors in the supplement's Table 1–2 layout.
A glove alone has no position in space: its position metrics are ``null``, so are all of a
method's metrics in a scenario where it gave no output (the depth camera under full occlusion).

The default benchmark (:func:`default_benchmark`) is a fixed, seeded set of sessions of users
that neither the depth network nor the glove model was trained on, each calibrating for 60 s
before every other kind of period.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import conventions as cv
from ..fusion.batch import track_recording
from ..fusion.options import TrackerOptions
from ..fusion.poses import METHODS, CalibrationState, FusedTrack
from ..io.recording.reader import read_recording
from ..memory import release_freed_memory
from ..sim.scenarios import PERIOD_KINDS, Scenario
from .angle_table import FLEXION_LABELS
from .depth_cache import DepthPoseCache
from .metrics import TABLE2_JOINTS, angle_error_table, joint_errors, mpjpe, pck, pck_auc

#: Methods without a position in space (their position metrics are null).
ANGLES_ONLY = ("glove", "glove_calibrated")
#: Methods that measure the wrist angles (the forearm IMU against the hand); the others leave them 0.
WRIST_MEASURED = ("glove_imu", "fused")
#: The default benchmark: (user, seed) per session, and its periods (kind, seconds).
BENCHMARK_SESSIONS = ((0, 101), (3, 102), (7, 103))
BENCHMARK_PERIODS = (
    ("visible", 60.0),
    ("partly_occluded", 15.0),
    ("fully_occluded", 15.0),
    ("out_of_view", 12.0),
    ("holding_object", 15.0),
    ("visible", 12.0),
)
#: The re-donning benchmark (``handfusion evaluate --scenario redon``): the default benchmark's users,
#: 60 s visible, the glove taken off and put on again at :data:`REDON_AT_S` (a fresh wear: new
#: per-sensor gains, offsets and placement), then visible and fully occluded.
REDON_PERIODS = (("visible", 60.0), ("visible", 20.0), ("fully_occluded", 15.0))
REDON_AT_S = 60.0
#: The suffix of a period kind scored after the session's first re-donning (``visible_redon``).
REDON_SUFFIX = "_redon"


@dataclass(frozen=True, eq=False)
class SessionResult:
    """One session tracked and compared with its truth at the output ticks.

    ``period (n,)`` indexes PERIOD_KINDS; ``truth_joints (n, 21, 3)``, ``truth_dofs (n, N_DOF)``;
    ``track`` the :class:`FusedTrack` (with every method's output); ``calibration`` the
    self-calibration's errors against the simulated user; ``motion`` the recording's ``motion``
    metadata where real motion drove the session (its file, shoulder mode, bridged gaps), else None;
    ``redon_s`` the times (s) the simulated glove was taken off and put on again.
    """

    name: str
    period: np.ndarray
    truth_joints: np.ndarray
    truth_dofs: np.ndarray
    track: FusedTrack
    calibration: dict = field(default_factory=dict)
    motion: dict | None = None
    redon_s: tuple[float, ...] = ()

    @property
    def after_redon(self) -> np.ndarray:
        """``(n,)`` bool: the ticks after the session's first re-donning of the glove."""
        if not self.redon_s:
            return np.zeros(len(self.period), bool)
        return np.asarray(self.track.timestamps, float) >= self.redon_s[0]

    def outputs(self, method: str) -> tuple[np.ndarray, np.ndarray]:
        """``(dofs (n, N_DOF), joints (n, 21, 3))`` of a method (NaN where it gave none)."""
        return self.track.methods[method]


def evaluate_recording(
    path,
    options: TrackerOptions = TrackerOptions(),
    depth_poses=None,
    progress: bool = False,
    depth_cache: DepthPoseCache | None = None,
    glove_model=None,
) -> SessionResult:
    """Track a simulated recording and line its truth up with the output ticks.

    ``depth_cache``: where the tracker's depth estimates of the recording are kept for the next
    evaluation (and taken from, when ``depth_poses`` is not given); ``glove_model``: the tracker's
    :class:`~handfusion.sensors.glove.model.GloveModel` (None: the shipped one)."""
    # The frames read as the tracker takes them; the truth of the IMUs and of the camera is not compared here.
    rec = read_recording(path, on_disk=_LEFT_ON_DISK)
    if "truth/glove" not in rec.streams:
        raise ValueError(f"{path}: no truth/glove stream (only simulated sessions carry the truth to evaluate against)")
    if depth_poses is None and depth_cache is not None and "depth" in rec.streams:
        depth_poses = depth_cache.get(path, options.search_every)
        if depth_poses is not None and len(depth_poses.hand_found) != len(rec["depth"].timestamps):
            depth_poses = None  # not this recording's frames after all
    track = track_recording(rec, depth_poses=depth_poses, options=options, progress=progress, glove_model=glove_model)
    if depth_cache is not None and track.depth_poses is not None:
        depth_cache.put(path, options.search_every, track.depth_poses)
    truth = rec["truth/glove"]
    t_truth = np.asarray(truth.timestamps, float)
    nearest = np.clip(np.searchsorted(t_truth, track.timestamps), 0, len(t_truth) - 1)
    prev = np.clip(nearest - 1, 0, len(t_truth) - 1)
    nearest = np.where(np.abs(t_truth[prev] - track.timestamps) < np.abs(t_truth[nearest] - track.timestamps), prev, nearest)
    calibration = _calibration_errors(track.calibration, rec.metadata)
    scenario = Scenario.from_dict(rec.metadata["scenario"])
    result = SessionResult(
        Path(path).stem,
        scenario.kind_index(track.timestamps),
        np.asarray(truth["joints"], float)[nearest],
        np.asarray(truth["dofs"], float)[nearest],
        _kept_track(track),
        calibration,
        rec.metadata.get("motion"),
        tuple(float(t) for t in rec.metadata.get("glove", {}).get("redon_s", ())),
    )
    del rec, track, truth
    release_freed_memory()
    return result


def _kept_track(track: FusedTrack) -> FusedTrack:
    """``track`` as a result keeps it until the summary: the same values, without the depth estimates
    (they went to the cache, or came from it), :meth:`~handfusion.fusion.poses.FusedTrack.lean`."""
    return dataclasses.replace(track.lean(), depth_poses=None)


#: The streams :func:`evaluate_recording` leaves on disk: the frames, and truth it does not compare with.
_LEFT_ON_DISK = ("depth", "truth/depth", "truth/imu")


def _calibration_errors(state: CalibrationState | None, metadata: dict) -> dict:
    """The tracker's self-calibration against the simulated user: bone lengths (mm), arm lengths
    and shoulder (mm), glove refits adopted."""
    from ..sim.users import User

    user = User.from_dict(metadata["user"])
    if state is None:
        return {"glove_refits_adopted": 0}
    out = {"glove_refits_adopted": int(state.glove_refits_adopted)}
    err = np.abs(state.phalange_lengths_mm - user.hand_model().phalange_lengths)
    out.update(bone_length_mae_mm=float(err.mean()), bone_length_max_mm=float(err.max()))
    arm = state.arm
    if arm is not None and arm.calibrated:
        out.update(
            upper_arm_error_mm=float(arm.upper_arm_mm - user.upper_arm_mm),
            forearm_error_mm=float(arm.forearm_mm - user.forearm_mm),
            # A shoulder that moves with the arm's posture (a swaying trunk): where it is on average over the labels.
            shoulder_error_mm=float(np.linalg.norm(_mean_shoulder(arm) - user.shoulder_mm)),
        )
    return out


def _mean_shoulder(arm) -> np.ndarray:
    """``(3,)`` mm: the calibration's shoulder, averaged over its labels' postures where it moves with them."""
    mean = [arm.report.get(f"mean_shoulder_{axis}_mm") for axis in "xyz"]
    return np.asarray(arm.shoulder_mm if not arm.moves_shoulder or None in mean else mean, float)


def _method_metrics(dofs, joints, truth_dofs, truth_joints, positions: bool, wrist: bool = False) -> dict | None:
    has = _has_output(dofs, joints, positions)
    if not has.any():
        return None
    out = {"frames": int(has.sum())}
    if positions:
        p, g = (joints, truth_joints) if has.all() else (joints[has], truth_joints[has])  # no copy of every frame
        err = joint_errors(p, g)
        out.update(
            mpjpe_mm=mpjpe(p, g),
            mpjpe_root_mm=mpjpe(p, g, "root_relative"),
            mpjpe_pa_mm=mpjpe(p, g, "procrustes"),
            pck20=pck(err, 20.0),
            pck_auc=pck_auc(err),
            wrist_mm=float(err[:, cv.WRIST].mean()),
        )
        del p, g, err  # before the angles' copies
    else:
        out.update(mpjpe_mm=None, mpjpe_root_mm=None, mpjpe_pa_mm=None, pck20=None, pck_auc=None, wrist_mm=None)
    dofs, truth_dofs = dofs[has], truth_dofs[has]  # selected once
    a_err = np.abs(dofs[:, cv.ARTICULATION] - truth_dofs[:, cv.ARTICULATION])
    table = angle_error_table(dofs, truth_dofs)
    out.update(
        angle_mean_rad=float(a_err.mean()),
        angle_median_rad=float(np.median(a_err)),
        angle_worst_median_rad=_worst_median(table, FLEXION_LABELS),
        table2_worst_median_rad=_worst_median(table, TABLE2_JOINTS),
        table2={j: table[j] for j in TABLE2_JOINTS},
        joints=table,
    )
    out["wrist_angle_median_rad"] = None
    if wrist:
        out["wrist_angle_median_rad"] = float(np.median(np.abs(dofs[:, cv.WRIST_DOFS] - truth_dofs[:, cv.WRIST_DOFS])))
    return out


def _worst_median(table: dict, joints) -> float:
    """rad: the largest median angle error among ``joints`` of an :func:`angle_error_table`."""
    return float(max(table[j]["median_rad"] for j in joints))


def _has_output(dofs, joints, positions: bool) -> np.ndarray:
    has = np.isfinite(dofs[:, cv.ARTICULATION]).all(axis=1)
    return has & np.isfinite(joints).all(axis=(1, 2)) if positions else has


def _like_for_like_row(method: str, own, fused, truth_d, truth_j) -> dict | None:
    """Fused against the single modality ``method`` on the frames that modality has output (``own``
    and ``fused`` each ``(dofs, joints)``): ``{"frames", "mpjpe_mm": (fused, method) | None,
    "table2_worst_median_rad": (fused, method)}``, None where the modality has no frame.  A modality
    seen on some frames only (depth at the edge of the view) is compared there, not with the fused
    pose over the whole period."""
    positions = method not in ANGLES_ONLY
    has = _has_output(*own, positions) & _has_output(*fused, positions)
    if not has.any():
        return None
    row = {"frames": int(has.sum()), "mpjpe_mm": None}
    if positions:
        truth_j = truth_j[has]
        row["mpjpe_mm"] = tuple(mpjpe(o[1][has], truth_j) for o in (fused, own))
        del truth_j
    truth_d = truth_d[has]
    tables = [angle_error_table(o[0][has], truth_d) for o in (fused, own)]
    row["table2_worst_median_rad"] = tuple(_worst_median(t, TABLE2_JOINTS) for t in tables)
    return row


def joint_jitter(joints) -> np.ndarray:
    """``(n,)`` mm/frame^2: each frame's mean joint acceleration, the norm of the second difference of
    ``joints (n, 21, 3)`` over the frames either side (NaN at the ends and beside a frame without joints)."""
    joints = np.asarray(joints, float)
    out = np.full(len(joints), np.nan)
    if len(joints) >= 3:
        out[1:-1] = np.linalg.norm(joints[2:] - 2.0 * joints[1:-1] + joints[:-2], axis=-1).mean(axis=-1)
    return out


def _pooled_jitter(per_session, selections) -> float | None:
    """The mean of :func:`joint_jitter` arrays over the selected frames of each session (None without any)."""
    values = np.concatenate([j[s] for j, s in zip(per_session, selections)])
    values = values[np.isfinite(values)]
    return float(values.mean()) if len(values) else None


def summarise(results) -> dict:
    """``{"scenarios": {kind: {method: metrics | None}}, "frames": {kind: n}, "like_for_like": {kind: ...}
    (:func:`_like_for_like_row` per modality), "truth_jitter_mm": {kind: mm/frame^2}, "sessions": [names],
    "calibration": {name: errors}}``, pooled over sessions; kind ``all`` pools every period.  A
    method with positions also has ``jitter_mm`` (:func:`joint_jitter`, to compare with the truth's)."""
    results = list(results)
    out = {
        "scenarios": {},
        "frames": {},
        "like_for_like": {},
        "truth_jitter_mm": {},
        "sessions": [r.name for r in results],
        "calibration": {r.name: r.calibration for r in results},
    }
    # Per session, before pooling: a second difference must not span two sessions.
    jitter = {m: [joint_jitter(r.outputs(m)[1]) for r in results] for m in METHODS if m not in ANGLES_ONLY}
    truth_jitter = [joint_jitter(r.truth_joints) for r in results]
    # A period after a re-donning is scored apart (``<kind>_redon``): the glove is a new wear there.
    redon = any(r.redon_s for r in results)
    kinds = [(k, kind, False) for k, kind in enumerate(PERIOD_KINDS)]
    kinds += [(k, kind + REDON_SUFFIX, True) for k, kind in enumerate(PERIOD_KINDS)] if redon else []
    for k, kind, after in kinds + [(-1, "all", None)]:
        sel = [
            (r, (r.period == k) & (r.after_redon == after) if after is not None else np.ones(len(r.period), bool))
            for r in results
        ]
        if not any(s.any() for _, s in sel):
            continue
        out["frames"][kind] = int(sum(s.sum() for _, s in sel))
        truth_d = _pooled([r.truth_dofs for r, _ in sel], sel)
        truth_j = _pooled([r.truth_joints for r, _ in sel], sel)
        # One method's pooled outputs at a time beside the fused ones (all of them at once were the
        # peak of an evaluation's memory); the same numbers as pooling them all first.
        fused = _pooled_outputs(sel, "fused")
        out["scenarios"][kind], like = {}, {}
        for m in METHODS:
            own = fused if m == "fused" else _pooled_outputs(sel, m)
            out["scenarios"][kind][m] = _method_metrics(*own, truth_d, truth_j, m not in ANGLES_ONLY, m in WRIST_MEASURED)
            row = _like_for_like_row(m, own, fused, truth_d, truth_j) if m != "fused" else None
            if row is not None:
                like[m] = row
            del own
        masks = [m for _, m in sel]
        for method, per_session in jitter.items():
            if out["scenarios"][kind][method] is not None:
                out["scenarios"][kind][method]["jitter_mm"] = _pooled_jitter(per_session, masks)
        out["truth_jitter_mm"][kind] = _pooled_jitter(truth_jitter, masks)
        out["like_for_like"][kind] = like
    return out


def _pooled_outputs(selections, method: str) -> tuple[np.ndarray, np.ndarray]:
    """``(dofs, joints)`` of ``method`` over the selected ticks of each ``(result, mask)`` of ``selections``."""
    return tuple(_pooled([r.outputs(method)[i] for r, _ in selections], selections) for i in (0, 1))


def _pooled(arrays, selections) -> np.ndarray:
    """The rows of each of ``arrays`` its ``(result, mask)`` of ``selections`` selects, one session
    after another: ``np.concatenate([a[mask], ...])`` written in place, without each session's copy."""
    counts = [int(np.count_nonzero(s)) for _, s in selections]
    out = np.empty((sum(counts), *arrays[0].shape[1:]), np.result_type(*arrays))
    start = 0
    for a, (_, s), n in zip(arrays, selections, counts):
        np.compress(s, a, axis=0, out=out[start : start + n])
        start += n
    return out


def format_summary(summary: dict) -> str:
    """The comparison table: MPJPE (absolute / root-relative / Procrustes-aligned, mm), PCK AUC (0-50 mm),
    the median angle error over all digit DOFs, the worst median of the supplement's Table 2 joints and
    the median wrist angle error (rad), and the joints' jitter (mm/frame^2, :func:`joint_jitter`; the
    truth's on its own line)."""
    w = max([16] + [len(kind) + 1 for kind in summary["scenarios"]])
    lines = [
        f"{'scenario':<{w}}{'method':<18}{'frames':>7}{'MPJPE':>8}{'root':>7}{'PA':>7}{'AUC':>6}{'ang med':>9}{'T2 worst':>9}"
        f"{'wrist':>7}{'jitter':>8}"
    ]
    fmt = lambda v, w, p: f"{v:>{w}.{p}f}" if isinstance(v, (int, float)) and math.isfinite(v) else f"{'-':>{w}}"  # noqa: E731
    for kind, row in summary["scenarios"].items():
        for method in METHODS:
            m = row.get(method)
            if m is None:
                lines.append(f"{kind:<{w}}{method:<18}{'-':>7}   (no output)")
                continue
            lines.append(
                f"{kind:<{w}}{method:<18}{m['frames']:>7}{fmt(m['mpjpe_mm'], 8, 1)}{fmt(m['mpjpe_root_mm'], 7, 1)}"
                f"{fmt(m['mpjpe_pa_mm'], 7, 1)}{fmt(m['pck_auc'], 6, 2)}{fmt(m['angle_median_rad'], 9, 3)}"
                f"{fmt(m['table2_worst_median_rad'], 9, 3)}{fmt(m.get('wrist_angle_median_rad'), 7, 3)}{fmt(m.get('jitter_mm'), 8, 2)}"
            )
        truth_jitter = summary.get("truth_jitter_mm", {}).get(kind)
        if truth_jitter is not None:
            lines.append(
                f"{kind:<{w}}{'(truth)':<18}{'':>7}{'':>8}{'':>7}{'':>7}{'':>6}{'':>9}{'':>9}{'':>7}{fmt(truth_jitter, 8, 2)}"
            )
        lines.append("")
    lines.append("fused against each modality on the frames that modality has output (fused / modality):")
    lines.append(f"{'scenario':<{w}}{'method':<18}{'frames':>7}{'MPJPE mm':>16}{'T2 worst rad':>16}")
    for kind, row in summary.get("like_for_like", {}).items():
        for method, m in row.items():
            mp = "-" if m["mpjpe_mm"] is None else "{:.1f} / {:.1f}".format(*m["mpjpe_mm"])
            lines.append(
                f"{kind:<{w}}{method:<18}{m['frames']:>7}{mp:>16}{'{:.3f} / {:.3f}'.format(*m['table2_worst_median_rad']):>16}"
            )
    return "\n".join(lines)


def benchmark_scenario() -> Scenario:
    return Scenario.from_durations("benchmark", BENCHMARK_PERIODS)


def default_benchmark(folder, progress: bool = False, scenario: str = "benchmark") -> list[Path]:
    """Simulate the default benchmark's sessions into ``folder`` (kept: an existing file is reused).

    ``scenario``: ``"benchmark"`` (:data:`BENCHMARK_PERIODS`) or ``"redon"`` (:data:`REDON_PERIODS`,
    the glove re-donned at :data:`REDON_AT_S`), each with the users and seeds of :data:`BENCHMARK_SESSIONS`."""
    from ..sim.session import SessionConfig, simulate_session

    if scenario not in BENCHMARK_SCENARIOS:
        raise ValueError(f"benchmark scenario must be one of {', '.join(BENCHMARK_SCENARIOS)}, got {scenario!r}")
    redon = scenario == "redon"
    periods = Scenario.from_durations("redon", REDON_PERIODS) if redon else benchmark_scenario()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for user, seed in BENCHMARK_SESSIONS:
        path = folder / f"{scenario}_user{user}_seed{seed}.mcap"
        if not path.exists():
            tmp = path.with_suffix(".partial")
            config = SessionConfig(scenario=periods, user=user, seed=seed, glove_redon_s=(REDON_AT_S,) if redon else ())
            simulate_session(config, tmp, progress=progress)
            tmp.replace(path)
        paths.append(path)
    return paths


#: The benchmarks :func:`default_benchmark` simulates.
BENCHMARK_SCENARIOS = ("benchmark", "redon")


def motion_sessions(motion_file, folder, shoulders=("recorded", "fixed"), progress: bool = False) -> list[Path]:
    """Simulate a session driven by the real motion of ``motion_file`` (a Qualisys TSV) per arm
    placement of ``shoulders`` into ``folder``, with the benchmark's first user and the scenario
    ``recorded`` over the recording; an existing file newer than the motion file is reused."""
    from ..sim.recorded_motion import motion_duration_s
    from ..sim.scenarios import RECORDED_SCENARIO
    from ..sim.session import SessionConfig, simulate_session

    motion_file, folder = Path(motion_file), Path(folder)
    scenario = Scenario.from_name(RECORDED_SCENARIO, motion_duration_s(motion_file))
    folder.mkdir(parents=True, exist_ok=True)
    user, seed = BENCHMARK_SESSIONS[0]
    paths = []
    for shoulder in shoulders:
        path = folder / f"motion_{motion_file.stem}_{shoulder}_user{user}_seed{seed}.mcap"
        if not path.exists() or path.stat().st_mtime < motion_file.stat().st_mtime:
            tmp = path.with_suffix(".partial")
            config = SessionConfig(
                scenario=scenario, user=user, seed=seed, motion_file=str(motion_file), motion_shoulder=shoulder
            )
            simulate_session(config, tmp, progress=progress)
            tmp.replace(path)
        paths.append(path)
    return paths


#: The issue's targets for a real-motion session: (scenario, method, metric, most mm).
MOTION_TARGETS = (("visible", "fused", "mpjpe_root_mm", 10.0), ("fully_occluded", "glove_imu", "wrist_mm", 20.0))


def format_motion_targets(name: str, summary: dict, motion: dict) -> str:
    """One line: a real-motion session's figures against :data:`MOTION_TARGETS`."""
    parts = []
    for kind, method, metric, most in MOTION_TARGETS:
        value = ((summary["scenarios"].get(kind) or {}).get(method) or {}).get(metric)
        shown = "no output" if value is None else f"{value:.1f} mm ({'meets' if value <= most else 'misses'} <= {most:g})"
        parts.append(f"{kind} {method} {metric.replace('_mm', '')} {shown}")
    gaps = len(motion.get("bridged_gaps", ()))
    return f"{name} ({motion.get('file')}, shoulder {motion.get('shoulder')}, {gaps} marker dropouts bridged): " + "; ".join(
        parts
    )


def session_paths(target) -> list[Path]:
    """The recordings to evaluate: a ``.mcap`` file or every one in a folder (sorted)."""
    target = Path(target)
    if target.is_dir():
        paths = sorted(target.glob("*.mcap"))
        if not paths:
            raise FileNotFoundError(f"{target}: no .mcap recordings in this folder")
        return paths
    if not target.exists():
        raise FileNotFoundError(f"{target}: no such session or folder")
    return [target]


def write_json(summary: dict, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=1, default=float))
    return path


def report_sessions(results) -> list:
    """:class:`~.report.ReportSession` views of :class:`SessionResult` s for :func:`~.report.write_report`."""
    from .report import MethodOutput, ReportSession

    sessions = []
    for r in results:
        methods = {
            m: MethodOutput(None if m in ANGLES_ONLY else r.outputs(m)[1], r.outputs(m)[0][:, cv.ARTICULATION]) for m in METHODS
        }
        depth_conf = np.where(np.isfinite(r.outputs("depth")[1]).all(axis=-1), 1.0, 0.0)  # joints present
        sessions.append(
            ReportSession(
                r.name,
                r.track.timestamps,
                r.period,
                r.truth_joints,
                r.truth_dofs[:, cv.ARTICULATION],
                methods,
                r.track.depth_confidence * depth_conf,
                r.track.shares[:, 0],
            )
        )
    return sessions


def format_calibration(summary: dict) -> str:
    """One line per session: what self-calibration learnt, against the simulated user."""
    lines = []
    for name, c in summary.get("calibration", {}).items():
        parts = []
        if "bone_length_mae_mm" in c:
            parts.append(f"bone lengths off by {c['bone_length_mae_mm']:.1f} mm on average (max {c['bone_length_max_mm']:.1f})")
        if "shoulder_error_mm" in c:
            parts.append(
                f"upper arm {c['upper_arm_error_mm']:+.0f} mm, forearm {c['forearm_error_mm']:+.0f} mm, "
                f"shoulder {c['shoulder_error_mm']:.0f} mm off"
            )
        else:
            parts.append("arm not calibrated")
        parts.append(f"{c.get('glove_refits_adopted', 0)} glove refits adopted")
        lines.append(f"{name}: " + "; ".join(parts))
    return "\n".join(lines)
