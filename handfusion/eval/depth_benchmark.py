"""``evaluate-depth``: accuracy and confidence quality on a held-out synthetic test set.

Test frames: users 0–19 (never used in training), the whole hand inside a 320x240 SR300-like
image at 300–700 mm, no objects in front of it (walls, bodies and tables may stand behind or
beside it; fingers may hide each other), sensor noise.  Each frame is estimated from scratch (no
previous pose).  Frames where no hand is reported count as errors of infinity in the PCK figures
and are left out of MPJPE (their number is printed).

``--cameras random`` is the held-out set of real-camera conditions (``SceneConfig.test_random``):
the same unseen users, a randomised camera per frame (structured light, active stereo, time of
flight; 320x240 to 1280x720; 0.2–2.0 m), half of the views egocentric with the arm entering from
the image border and a desk underneath, the others third person with a torso and head behind,
40 % of the hands holding a cylinder, box or ball, the whole hand in the image.  A held object may
hide most of the hand: where fewer than half the joints are visible in some frames, the report
gives the found share of the frames with the hand visible and of the others apart, and of the
frames whose hand the sensor measured (:func:`measured_joints`: a structured-light camera far away
may return little of a hand in view).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np

from .. import conventions as cv
from .metrics import auroc, pck, pck_auc


@dataclass(frozen=True)
class EvalResult:
    """Per-frame results: ``errors (N, 21)`` mm (inf where no hand was found), ``confidence (N, 21)``,
    ``visibility (N, 21)``, ``found (N,)``, ``ms (N,)`` total time per frame; ``conditions``: per
    frame ``(family, view, held object, distance bin, camera model)`` of a randomised-camera set."""

    errors: np.ndarray
    confidence: np.ndarray
    visibility: np.ndarray
    found: np.ndarray
    ms: np.ndarray
    conditions: tuple = ()  # per frame (family, view, held, distance, model) with randomised cameras, else empty
    measured: np.ndarray | None = None  # (N, 21): visible and measured by the sensor (measured_joints); None: not known


def run_eval(
    estimator,
    n_frames: int = 500,
    seed: int = 12345,
    progress: bool = False,
    cameras: str = "sr305",
    fit_model: bool | None = None,
) -> EvalResult:
    """Estimate ``n_frames`` test frames (see the module docstring) of the ``cameras`` set; ``fit_model``:
    as :meth:`~handfusion.sensors.depth.estimator.DepthPoseEstimator.estimate` takes it (default: the estimator's)."""
    from ..camera import CAMERA_MODELS
    from ..sensors.depth.synth.config import SceneConfig
    from ..sensors.depth.synth.frames import frame_rng, synth_frame

    scene = SceneConfig.test() if cameras == "sr305" else SceneConfig.test_random()
    errors = np.full((n_frames, cv.N_HD_JOINTS), np.inf)
    conf = np.zeros((n_frames, cv.N_HD_JOINTS))
    vis = np.zeros((n_frames, cv.N_HD_JOINTS), bool)
    measured = np.zeros((n_frames, cv.N_HD_JOINTS), bool)
    found = np.zeros(n_frames, bool)
    ms = np.zeros(n_frames)
    conditions: list = []
    items = range(n_frames)
    if progress:
        from tqdm import tqdm

        items = tqdm(items, desc="evaluate-depth", unit="frame", leave=False, file=sys.stderr)
    for i in items:
        fr = synth_frame(frame_rng(seed, i), scene)
        if fr.camera:
            z = fr.palm[2]
            distance = "0.2-0.5 m" if z < 500.0 else "0.5-1.0 m" if z < 1000.0 else "1.0-2.0 m"
            conditions.append((CAMERA_MODELS[fr.camera].family, fr.view, fr.held or "none", distance, fr.camera))
        pose = estimator.estimate(fr.depth, fr.intrinsics, fit_model=fit_model)
        vis[i] = fr.visibility
        measured[i] = measured_joints(fr.depth, fr.intrinsics, fr.joints, fr.visibility)
        ms[i] = pose.timings.get("total", np.nan)
        if pose.hand_found:
            found[i] = True
            errors[i] = np.linalg.norm(pose.joints - fr.joints, axis=1)
            conf[i] = pose.confidence
    return EvalResult(errors, conf, vis, found, ms, tuple(conditions), measured)


#: A frame's hand counts as visible where at least this share of its joints is (in view, not occluded).
VISIBLE_HAND_SHARE = 0.5
#: A visible joint counts as measured where the sensor returned depth within this lateral radius of
#: it (mm at the joint's depth, at least one pixel) ...
MEASURED_RADIUS_MM = 10.0
#: ... between this far in front of the joint's centre (its skin, a finger over it, noise) and
_MEASURED_FRONT_MM = 40.0
#: this far behind it (noise, a time-of-flight camera's multipath): anything further is another surface.
_MEASURED_BEHIND_MM = 25.0


def measured_joints(depth, intrinsics, joints, visibility) -> np.ndarray:
    """``(21,)`` bool: the ``visibility (21,)`` joints whose surface the sensor measured in the
    captured ``depth (H, W)`` counts (0 = no data; ``intrinsics.depth_unit_mm`` each).

    Visibility alone is geometric (in view, unoccluded); a structured-light camera loses thin or
    far structures near every depth edge, so a hand can be in view and yet not in the frame.  A joint
    ``joints (21, 3)`` mm is measured where some pixel within :data:`MEASURED_RADIUS_MM` of its
    projection holds a depth from 40 mm in front of it to 25 mm behind it.  (Not ``evaluate-real``'s
    :func:`~handfusion.sensors.depth.eval_real.joints_on_surface`, which tests an estimate against
    the surface and wants a quarter of the joint's disc on it: on the true joints it calls 22 of the
    random set's visible hands lost where the estimator found 9 of them; this test 14, found 5.)"""
    joints = np.asarray(joints, float)
    depth_mm = np.asarray(depth, np.float32) * np.float32(intrinsics.depth_unit_mm)
    z = joints[:, 2]
    uv = intrinsics.project(joints)
    radius_px = np.maximum(1.0, intrinsics.fx * MEASURED_RADIUS_MM / np.where(z > 0, z, np.inf))
    reach = int(np.ceil(min(float(radius_px.max()), 40.0)))
    du, dv = np.meshgrid(np.arange(-reach, reach + 1), np.arange(-reach, reach + 1))
    near = np.hypot(du, dv).ravel()[None, :] <= radius_px[:, None]  # (21, window)
    centre = np.nan_to_num(np.floor(uv + 0.5), nan=-1e6).astype(np.int64)
    u = centre[:, :1] + du.ravel()[None, :]
    v = centre[:, 1:] + dv.ravel()[None, :]
    inside = (u >= 0) & (u < intrinsics.width) & (v >= 0) & (v < intrinsics.height)
    seen = depth_mm[np.clip(v, 0, intrinsics.height - 1), np.clip(u, 0, intrinsics.width - 1)]
    surface = (seen > 0) & (seen >= z[:, None] - _MEASURED_FRONT_MM) & (seen <= z[:, None] + _MEASURED_BEHIND_MM)
    return np.asarray(visibility, bool) & np.any(near & inside & surface, axis=1)


def visible_hand(visibility) -> np.ndarray:
    """``(N,)`` bool from ``visibility (N, 21)``: at least :data:`VISIBLE_HAND_SHARE` of the joints visible."""
    return np.asarray(visibility, bool).mean(axis=-1) >= VISIBLE_HAND_SHARE


def format_report(r: EvalResult, correct_mm: float = 20.0, cameras: str = "sr305") -> str:
    """The evaluate-depth table."""
    from scipy.stats import spearmanr

    n = len(r.found)
    f = r.found
    e_found = r.errors[f]
    from ..sensors.depth.synth.config import N_TEST_USERS

    where = (
        "320x240, 300-700 mm"
        if cameras == "sr305"
        else "randomised cameras 320x240-1280x720, 200-2000 mm, egocentric / third person, held objects"
    )
    lines = [
        f"held-out test: {n} frames, users 0-{N_TEST_USERS - 1} (never trained on), {where}; "
        f"hand found in {int(f.sum())} ({f.mean():.1%})"
    ]
    seen = visible_hand(r.visibility)
    if not seen.all():  # a held object or the image border may hide most of the hand
        lines.append(
            f"hand visible (at least half its joints in view, unoccluded) in {int(seen.sum())} frames: found in "
            f"{int(f[seen].sum())} ({f[seen].mean() if seen.any() else float('nan'):.1%}); in the other {int((~seen).sum())}: "
            f"{f[~seen].mean():.1%}"
        )
    if r.measured is not None and not np.array_equal(visible_hand(r.measured), seen):
        got = visible_hand(r.measured)
        lost = seen & ~got
        lines.append(
            f"hand measured (at least half its joints visible and in the depth the sensor returned) in {int(got.sum())} "
            f"frames: found in {int(f[got].sum())} ({f[got].mean() if got.any() else float('nan'):.1%}); "
            f"{int(lost.sum())} of the frames with the hand visible lost it in the sensor (found in {int(f[lost].sum())})"
        )
    if not f.any():
        return "\n".join(lines + ["no hand found in any frame"])
    vis = r.visibility[f]
    lines += [
        f"MPJPE            {e_found.mean():7.2f} mm   (median {np.median(e_found):.2f} mm; visible joints {e_found[vis].mean():.2f}, "
        f"hidden {e_found[~vis].mean() if (~vis).any() else float('nan'):.2f})",
        f"PCK@20mm         {pck(r.errors, 20.0):7.3f}      (all frames, not-found = miss)",
        f"PCK AUC 0-50mm   {pck_auc(r.errors):7.3f}",
        f"mean frame time  {np.nanmean(r.ms):7.1f} ms",
    ]
    c, e = r.confidence[f].ravel(), e_found.ravel()
    rho = float(spearmanr(c, e).statistic) if len(c) > 2 else float("nan")
    roc = auroc(1.0 - c, e > correct_mm)
    lines += [
        f"confidence: Spearman rho(confidence, error) = {rho:.3f}   (target <= -0.5)",
        f"confidence: AUROC flagging errors > {correct_mm:g} mm = {roc:.3f}   (target >= 0.85; {np.mean(e > correct_mm):.1%} of joints are such errors)",
        "",
        f"{'joint':<12} {'mean mm':>8} {'median':>8} {'PCK@20':>7} {'conf':>6} {'visible':>8}",
    ]
    for k, name in enumerate(cv.HD_JOINTS):
        ek = e_found[:, k]
        lines.append(
            f"{name:<12} {ek.mean():8.2f} {np.median(ek):8.2f} {pck(r.errors[:, k], 20.0):7.3f} "
            f"{r.confidence[f, k].mean():6.3f} {vis[:, k].mean():8.2f}"
        )
    if r.conditions:
        lines += ["", f"{'condition':<32} {'frames':>6} {'found':>7} {'MPJPE':>8} {'PCK@20':>7}"]
        cond = np.array(r.conditions, dtype=object).reshape(n, -1)
        for col, title in ((0, "camera"), (4, "model"), (1, "view"), (2, "held"), (3, "palm at")):
            for value in sorted(set(cond[:, col])):
                m = cond[:, col] == value
                mf = m & f
                mpjpe = f"{r.errors[mf].mean():8.2f}" if mf.any() else f"{'-':>8}"
                lines.append(
                    f"{title + ' ' + value:<32} {int(m.sum()):6d} {f[m].mean():7.1%} {mpjpe} {pck(r.errors[m], 20.0):7.3f}"
                )
    return "\n".join(lines)


def training_line(training: dict) -> str:
    """A weights file's ``training`` record in words, with the runs it started from."""
    line = f"{training.get('steps')} steps, {training.get('frames')} frames, {training.get('minutes', 0):.1f} min of training"
    before = training.get("started_from")
    if before:
        line += f", started from {before['weights']}"
        if before.get("training"):
            line += f" ({training_line(before['training'])})"
    return line


def run_eval_command(args) -> int:
    from ..sensors.depth.cascade import DepthPoseCascade, load_estimator

    est = load_estimator(args.weights)
    fit = est.fit_model and not getattr(args, "no_fit", False)
    start = time.perf_counter()
    cameras = getattr(args, "cameras", "sr305")
    result = run_eval(est, args.frames, args.seed, progress=sys.stderr.isatty(), cameras=cameras, fit_model=fit)
    print(format_report(result, cameras=cameras))
    named = zip(est.names, est.estimators) if isinstance(est, DepthPoseCascade) else [("", est)]
    for name, one in named:
        tr = one.training
        if tr:
            label = f"model {name}" if name else "model"
            print(f"\n{label}: {training_line(tr)}")
    print(
        f"({time.perf_counter() - start:.1f} s; seed {args.seed}; single-threaded; network run by {est.backend}; "
        f"{'sphere-mesh fit to the depth' if fit else 'no model fit'}"
        f"{' - ' + est.backend_note if est.backend_note else ''})"
    )
    return 0
