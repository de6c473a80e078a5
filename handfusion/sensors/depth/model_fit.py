"""Generative refinement: the sphere-mesh hand fitted to the observed depth, from the network's joints.

The hybrid discriminative + generative design of Tkach et al. (2016, 2017) and Tagliasacchi et
al. (2015): the network's joints give the start (DOFs and global pose by fixed-plane angle
extraction, :func:`~handfusion.hand.angles.angles_from_joints`), then a few Levenberg–Marquardt
iterations minimise, over the 28 DOFs (global pose, wrist, digits; no twists):

* data-to-model: each observed hand point's distance to the model surface (nearest capsule or
  wedge of the sphere mesh, minus its radius), Huber-weighted;
* model-to-silhouette: a model sample (sphere centre or block midpoint) projecting outside the
  observed hand silhouette is pulled towards its nearest silhouette pixel (image distance in mm
  at the sample's depth); one projecting inside it whose front surface lies in front of the
  observed depth (the camera saw through where the model is) is pushed back;
* joint limits (:data:`~handfusion.conventions.DOF_LOWER` / ``DOF_UPPER``) of the wrist and
  digits: the start and every step are projected into them (a penalty term, tried first, let the
  linearised steps overshoot far past them, where its Jacobian was still zero);
* a weak prior on the network's joints (weighted by their confidence: it holds the hidden parts
  where no data speaks) and, while tracking, a temporal prior on the previous fit's DOFs.

There is no collision term (fingers may interpenetrate).

Correspondences are fixed per iteration; the Jacobian is analytic (:mod:`.fit_energy`: the
centres' derivatives along the kinematic chain and the envelope theorem, a point's distance to a
block moving with the block's closest point along the normal).  The iterations may stop early, once
a step no longer lowers the energy by a ``min_decrease`` share (off by default).  While tracking,
where the network's joints agree with the previous fit's, the fit may take fewer points and start
from the previous fit (:class:`FitConfig` ``agreed_max_points``, ``warm_start``; both off by
default: measured, in the README, as costing accuracy).

The fit's rooms: :mod:`.fit_result` (its values: :class:`FitConfig`, :class:`ObservedHand`,
:class:`ModelFit`, the mirror images), :mod:`.fit_geometry` (the sphere mesh: distance kernel,
centre derivatives, silhouette discs), :mod:`.fit_energy` (residuals and Jacobian); this module
cuts the observed hand out of the depth and runs the solver.  Their public names are importable
from here.

Label-free measures of the fit (as Tkach et al. 2016 report them on real sequences):

* **E3D** (mm): mean distance of the observed hand points to the fitted model's surface;
* **E2D** (px): mean, over the model's samples, of the image distance of each sample's
  projection outside the observed silhouette (0 inside).

The observed hand: valid pixels inside the crop cube about the start's palm centre (the
silhouette), and of their 3D points those within ``gate_mm`` of the start model's surface and
not past the end of its forearm stub (the hand points: the rest of the forearm and surfaces
behind the hand fall away).
"""

from __future__ import annotations

import time
from dataclasses import replace
from functools import cache

import numpy as np
from numba import njit

from ... import conventions as cv
from ...camera import CameraIntrinsics
from ...hand.angles import angles_from_joints
from ...hand.model import REFERENCE_BREADTH_MM, REFERENCE_LENGTH_MM, HandModel, default_hand
from ...hand.reconstruction import phalange_lengths_from_joints
from .fit_energy import errors, normal_equations, residuals, within_limits
from .fit_geometry import (
    _geometry,
    model_silhouette,
    near_surface,
    posed_centres,
    surface_distance,
    surface_distance_reference,
    wedge_normals,
)
from .fit_result import FitConfig, ModelFit, ObservedHand, mirror_dofs, mirror_model

__all__ = [
    "FitConfig",
    "ModelFit",
    "ObservedHand",
    "fit_hand_model",
    "mirror_dofs",
    "mirror_model",
    "model_for_joints",
    "model_silhouette",
    "near_surface",
    "observe_hand",
    "posed_centres",
    "surface_distance",
    "surface_distance_reference",
    "wedge_normals",
]


# --------------------------------------------------------------------------- the observed hand


def _forearm_ends(centres, model: HandModel):
    """The middle of the wrist's top centres and of the forearm stub's bottom ones, ``(3,)`` mm each."""
    names = {n: i for i, n in enumerate(model.centre_names)}
    top = centres[[names["wrist_top_left"], names["wrist_top_right"]]].mean(axis=0)
    bottom = centres[[names["wrist_bottom_left"], names["wrist_bottom_right"]]].mean(axis=0)
    return top, bottom


def _spread(n: int, k: int) -> np.ndarray:
    """At most ``k`` indices spread evenly over ``range(n)`` (pixels in raster order: even in the image)."""
    return np.arange(n) if n <= k else np.linspace(0, n - 1, k).astype(np.intp)


def observe_hand(
    depth_mm, intrinsics: CameraIntrinsics, start_centres, model: HandModel, config: FitConfig = FitConfig()
) -> ObservedHand | None:
    """Cut the hand out of ``depth_mm (H, W)`` about the model posed at ``start_centres (n, 3)``."""
    c = np.asarray(start_centres, float)
    palm = c[_geometry(model).joint_centres].mean(axis=0)
    if not (np.all(np.isfinite(palm)) and palm[2] > 50.0):
        return None
    h = config.crop_half_mm
    # The window: the cube's image and the start model's, with a margin for the fit to move in.
    uv = intrinsics.project(np.concatenate([[palm - [h, h, 0.0], palm + [h, h, 0.0]], c]))
    uv = uv[np.isfinite(uv).all(axis=1)]
    height, width = intrinsics.shape
    margin = 10
    u0, v0 = (int(np.clip(np.floor(uv[:, i].min()) - margin, 0, lim - 1)) for i, lim in ((0, width), (1, height)))
    u1, v1 = (int(np.clip(np.ceil(uv[:, i].max()) + margin + 1, 1, lim)) for i, lim in ((0, width), (1, height)))
    if u1 - u0 < 2 or v1 - v0 < 2:
        return None
    depth_mm = np.asarray(depth_mm)
    if depth_mm.dtype.kind not in "fiu":
        depth_mm = depth_mm.astype(np.float64)
    win = np.empty((v1 - v0, u1 - u0))
    mask = np.empty(win.shape, np.bool_)
    us, vs = np.empty(win.size, np.int64), np.empty(win.size, np.int64)
    count = _cut_window(depth_mm, u0, v0, float(palm[2]), float(h), win, mask, us, vs)
    us, vs = us[:count], vs[:count]
    if count < 20:
        return None
    # A first subsample keeps the gate cheap; the gate keeps what lies near the start's surface.
    pre = _spread(len(us), 4 * config.max_points)
    z = win[vs[pre], us[pre]]
    pts = np.empty((len(pre), 3))
    pts[:, 0] = (us[pre] + (u0 - intrinsics.cx)) * (z / intrinsics.fx)
    pts[:, 1] = (vs[pre] + (v0 - intrinsics.cy)) * (z / intrinsics.fy)
    pts[:, 2] = z
    # The forearm goes on past the model's stub of it: points beyond the stub's end are not the hand.
    top, bottom = _forearm_ends(c, model)
    axis = bottom - top
    beyond = (pts - bottom) @ axis > 0.0
    near = np.flatnonzero(near_surface(pts, c, model.radii, _geometry(model), config.gate_mm) & ~beyond)
    if len(near) < 10:
        return None
    keep = near[_spread(len(near), config.max_points)]
    sil = _spread(len(us), config.silhouette_samples)
    return ObservedHand(pts[keep], mask, win, (u0, v0), np.stack([us[sil] + u0, vs[sil] + v0], axis=1).astype(float))


@njit(cache=True)
def _cut_window(depth, u0, v0, centre_mm, half_mm, win, mask, us, vs):
    """The window of ``depth`` at ``(u0, v0)`` as float mm into ``win``, its pixels of valid depth
    within ``half_mm`` of ``centre_mm`` into ``mask`` and (in raster order) ``us``, ``vs``; their count."""
    count = 0
    for r in range(win.shape[0]):
        for c in range(win.shape[1]):
            z = float(depth[v0 + r, u0 + c])
            win[r, c] = z
            inside = z > 0.0 and abs(z - centre_mm) <= half_mm
            mask[r, c] = inside
            if inside:
                us[count], vs[count] = c, r
                count += 1
    return count


# --------------------------------------------------------------------------- the fit


def model_for_joints(joints, side: str = "right", calibrated: HandModel | None = None) -> HandModel:
    """The hand to fit: ``calibrated`` (the user's shape) when given, else the template
    :func:`~handfusion.hand.model.default_hand` of ``side`` scaled to the median ratio of the
    joints' phalange lengths to its own (kept within 0.8–1.25, in steps of 0.02 so that a few
    models serve a whole recording)."""
    if calibrated is not None:
        return calibrated
    template = default_hand(side)
    ratios = (phalange_lengths_from_joints(np.asarray(joints, float)) / template.phalange_lengths).ravel()
    ratios = ratios[~np.isnan(ratios)]  # np.nanmedian's value, without its slow path for small arrays
    ratio = float(np.median(ratios)) if len(ratios) else float("nan")
    s = float(np.clip(np.round((ratio if np.isfinite(ratio) else 1.0) / 0.02) * 0.02, 0.8, 1.25))
    return default_hand(side, REFERENCE_LENGTH_MM * s, REFERENCE_BREADTH_MM * s)


@cache
def warm_up_fit(config: FitConfig = FitConfig()) -> None:
    """Fit the template hand, from scratch and then tracking, to a small synthetic frame (a wall just
    behind it), so that the fit's compiled kernels load before the first frame, not on it (once per
    process and configuration: every estimator after the first finds them loaded)."""
    joints = default_hand().rest_joints + [0.0, 0.0, 400.0]
    intrinsics = CameraIntrinsics(96, 96, 100.0, 100.0, 47.5, 47.5)
    depth = np.full((96, 96), joints[:, 2].mean() + 10.0, np.float32)
    fit = fit_hand_model(depth, intrinsics, joints, config=config)
    if fit is not None:
        fit_hand_model(depth, intrinsics, joints, previous_dofs=fit.dofs, config=config)


def fit_hand_model(
    depth_mm,
    intrinsics: CameraIntrinsics,
    joints,
    confidence=None,
    model: HandModel | None = None,
    previous_dofs=None,
    config: FitConfig = FitConfig(),
    side: str = "right",
) -> ModelFit | None:
    """Fit the sphere-mesh hand to ``depth_mm (H, W)`` (mm, 0 = no data) from the start ``joints
    (21, 3)`` mm (the network's, camera frame) with ``confidence (21,)``.

    ``model``: the hand to fit (default :func:`model_for_joints`); ``previous_dofs (N_DOF,)``: the
    last frame's fit while tracking (the temporal prior).  Returns a :class:`ModelFit`, or None when
    no observed hand points lie near the start."""
    t0 = time.perf_counter()
    joints = np.asarray(joints, float)
    if joints.shape != (cv.N_HD_JOINTS, 3) or not np.all(np.isfinite(joints)):
        return None
    model = model_for_joints(joints, side) if model is None else model
    conf = np.ones(cv.N_HD_JOINTS) if confidence is None else np.clip(np.asarray(confidence, float), 0.0, 1.0)
    start_w = config.joint_prior_weight * (0.25 + conf)
    prev = None if previous_dofs is None else np.asarray(previous_dofs, float)[: cv.N_DOF]
    if prev is not None and not (prev.shape == (cv.N_DOF,) and np.all(np.isfinite(prev))):
        prev = None
    geo = _geometry(model)
    agreed = False
    if prev is not None and (config.warm_start or config.agreed_max_points != config.max_points):
        # The previous fit where the network agrees with it: a frame that moved little.
        d_prev = within_limits(prev)
        c_prev, dc_prev = posed_centres(d_prev, model, derivatives=config.warm_start)
        agreed = float(np.linalg.norm(c_prev[geo.joint_centres] - joints, axis=1).mean()) <= config.agree_mm
    warm = agreed and config.warm_start
    if warm:  # the angle extraction and the first steps from the network's joints would mostly find it again
        dofs, centres, dc = d_prev, c_prev, dc_prev
    else:
        dofs = angles_from_joints(joints, "fixed", model)
        if not np.all(np.isfinite(dofs)):
            return None
        dofs = within_limits(dofs)
        centres, dc = posed_centres(dofs, model)
    if agreed and config.agreed_max_points != config.max_points:
        hand = observe_hand(depth_mm, intrinsics, centres, model, replace(config, max_points=config.agreed_max_points))
    else:
        hand = observe_hand(depth_mm, intrinsics, centres, model, config)
    t1 = time.perf_counter()
    if hand is None:
        return None
    iterations = config.warm_iterations if warm else config.iterations
    min_decrease = config.warm_min_decrease if warm else config.min_decrease
    r, parts = residuals(dofs, centres, model, hand, intrinsics, config, joints, start_w, prev)
    start_err = errors(parts[0], parts[7])
    energy = float(r @ r)
    lam = config.damping
    hess = g = None
    limit = np.where(np.arange(len(dofs)) < 3, config.max_step_mm, config.max_step_rad)
    eye = np.eye(len(dofs))
    tried = 0
    while tried < iterations:
        tried += 1
        if hess is None:  # at a new point: its derivatives (closed form) and normal equations
            if dc is None:
                _, dc = posed_centres(dofs, model)
            # Compiled, not BLAS: matrices this small run slower on BLAS threads (tenfold on a
            # loaded two-core machine).
            hess, g = normal_equations(dc, parts, r, model, intrinsics, config, start_w, prev is not None)
        step = -np.linalg.solve(hess + lam * (np.diag(np.diag(hess)) + 1e-6 * eye), g)
        # A trust region on top of the damping: the linearisation holds for tenths of a radian, and
        # a longer step, clipped at a limit, can land a folded finger in a lower energy.
        step = step / max(1.0, float(np.max(np.abs(step) / limit)))
        trial = within_limits(dofs + step)
        c_trial, _ = posed_centres(trial, model, derivatives=False)
        r_trial, parts_trial = residuals(trial, c_trial, model, hand, intrinsics, config, joints, start_w, prev)
        e_trial = float(r_trial @ r_trial)
        if e_trial < energy:
            converged = energy - e_trial < min_decrease * energy
            dofs, centres, r, parts, energy = trial, c_trial, r_trial, parts_trial, e_trial
            dc = hess = None
            lam = max(lam / 3.0, 1e-7)
            if converged:  # the step no longer buys enough: the next ones would buy less
                break
        else:
            lam *= 8.0
    dist, idx, w, nrm, huber, samples, mm_per_px, offset, conflict, excess = parts
    e3d, e2d = errors(dist, offset)
    # Per joint: the data distances of the points nearest a block its sphere belongs to, and its
    # own sample's distance outside the silhouette (in mm at its depth).
    n = len(model.centre_names)
    owner = np.zeros((len(dist), n), bool)
    held = (w > 0).ravel()
    owner[np.repeat(np.arange(len(dist)), 3)[held], idx.ravel()[held]] = True
    owner = owner[:, geo.joint_centres].astype(float)  # (P, 21)
    count = owner.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        local = np.abs(dist) @ owner / count
    sil_mm = np.linalg.norm(offset[geo.joint_centres], axis=1) * mm_per_px[geo.joint_centres]
    joint_error = np.where(count > 0, np.nan_to_num(local) + sil_mm, np.where(sil_mm > 0, sil_mm, np.nan))
    t2 = time.perf_counter()
    return ModelFit(
        dofs,
        centres[geo.joint_centres].copy(),
        centres,
        model,
        e3d,
        e2d,
        start_err[0],
        start_err[1],
        joint_error,
        len(dist),
        joints,
        {"observe": 1e3 * (t1 - t0), "fit": 1e3 * (t2 - t1)},
        agreed,
        warm,
        tried,
    )
