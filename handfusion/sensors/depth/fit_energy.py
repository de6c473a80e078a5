"""The model fit's energy: its stacked residuals (mm) at a pose and their Jacobian over the DOFs.

Terms (see :mod:`.model_fit`): data-to-model (each observed hand point's signed distance to the
surface, Huber-weighted), model-to-silhouette (samples projecting outside the observed silhouette
pulled to its nearest sampled pixel, samples in front of the observed depth pushed back), the
prior on the network's joints and the temporal prior on the previous fit.

The Jacobian is analytic: the centres' derivatives in closed form
(:func:`~.fit_geometry.posed_centres`), a point's distance moving with its closest block's
point along the normal (the envelope theorem, correspondences held fixed), the samples' projections
differentiated through the pinhole.  The loops over points and samples are numba kernels.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ... import conventions as cv
from ...camera import CameraIntrinsics
from ...hand.model import HandModel
from .fit_geometry import _geometry, surface_distance
from .fit_result import FitConfig, ObservedHand


def _view_arguments(hand, intrinsics) -> tuple:
    """The observed hand's silhouette window and the camera, as the compiled kernels take them."""
    return (
        hand.mask,
        hand.window_mm,
        int(hand.origin[0]),
        int(hand.origin[1]),
        np.ascontiguousarray(hand.silhouette_px, dtype=np.float64),
        float(intrinsics.fx),
        float(intrinsics.fy),
        float(intrinsics.cx),
        float(intrinsics.cy),
        int(intrinsics.width),
        int(intrinsics.height),
    )


def model_samples(centres, model: HandModel) -> tuple[np.ndarray, np.ndarray]:
    """``(K, 3)`` mm the model's samples (every centre, then every segment's midpoint) posed at
    ``centres (n, 3)``, and ``(K,)`` their radii."""
    seg = _geometry(model).segments
    c = np.asarray(centres, float)
    r = np.asarray(model.radii, float)
    return (
        np.concatenate([c, 0.5 * (c[seg[:, 0]] + c[seg[:, 1]])]),
        np.concatenate([r, 0.5 * (r[seg[:, 0]] + r[seg[:, 1]])]),
    )


def silhouette_terms(samples, radii_s, hand: ObservedHand, intrinsics: CameraIntrinsics, config: FitConfig):
    """Per model sample: ``(K, 2)`` image offset (px) to the nearest sampled silhouette pixel where
    it projects outside the silhouette (0 inside, and 0 outside the image, where nothing was seen),
    and ``(K,)`` the depth conflict (mm, < 0 where its front lies in front of the observed depth
    there, else 0)."""
    s = np.ascontiguousarray(samples, dtype=np.float64)
    offset = np.zeros((len(s), 2))
    conflict = np.zeros(len(s))
    _silhouette_kernel(
        s,
        np.ascontiguousarray(radii_s, dtype=np.float64),
        *_view_arguments(hand, intrinsics),
        float(config.front_tolerance_mm),
        offset,
        conflict,
    )
    return offset, conflict


@njit(cache=True)
def _silhouette_kernel(s, radii_s, mask, window, u0, v0, sil, fx, fy, cx, cy, width, height, tol, offset, conflict):
    hh, ww = mask.shape
    for k in range(s.shape[0]):
        z = s[k, 2]
        if not z > 0.0:
            continue  # behind the camera: not seen, nothing contradicted
        u = fx * s[k, 0] / z + cx
        v = fy * s[k, 1] / z + cy
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        col = int(np.floor(u + 0.5)) - u0
        row = int(np.floor(v + 0.5)) - v0
        if 0 <= col < ww and 0 <= row < hh and mask[row, col]:
            conflict[k] = min(z - radii_s[k] + tol - window[row, col], 0.0)
            continue
        if u < -0.5 or u > width - 0.5 or v < -0.5 or v > height - 0.5:
            continue  # outside the image nothing was seen
        best, du, dv = np.inf, 0.0, 0.0
        for q in range(sil.shape[0]):
            a, b = u - sil[q, 0], v - sil[q, 1]
            d = a * a + b * b
            if d < best:
                best, du, dv = d, a, b
        offset[k, 0], offset[k, 1] = du, dv


def temporal_scale(config: FitConfig) -> np.ndarray:
    """``(N_DOF,)`` the temporal prior's weight per DOF (mm per mm or per rad)."""
    s = np.full(cv.N_DOF, config.temporal_mm_per_rad)
    s[cv.GLOBAL_TRANSLATION] = config.temporal_mm_per_mm
    return s


def residuals(dofs, centres, model, hand, intrinsics, config, start_joints, start_w, prev):
    """Stacked residuals (mm) at ``centres`` and the pieces the Jacobian needs: ``(r, (dist, idx,
    w, nrm, huber, samples, mm_per_px, offset, conflict, excess))``.

    The data distances by :func:`~.fit_geometry.surface_distance`, everything else in one compiled
    pass (the numpy expressions of :func:`residuals_reference`, whose dozens of small array
    operations cost more than the arithmetic)."""
    geo = _geometry(model)
    dist, idx, w, nrm = surface_distance(hand.points, centres, model.radii, geo)
    c = np.ascontiguousarray(centres, dtype=np.float64)
    n_c, n_s, n_j = len(c), len(geo.segments), len(geo.joint_centres)
    n_k = n_c + n_s
    has_prev = prev is not None
    n_t = len(dofs) if has_prev else 0
    r = np.empty(len(dist) + 3 * n_k + 3 * n_j + n_t)
    huber = np.empty(len(dist))
    samples = np.empty((n_k, 3))
    radii_s = np.empty(n_k)
    offset = np.zeros((n_k, 2))
    conflict = np.zeros(n_k)
    mm_per_px = np.empty(n_k)
    excess = np.empty(n_k)
    _residual_kernel(
        dist,
        float(config.huber_mm),
        c,
        np.asarray(model.radii, dtype=np.float64),
        geo.segments,
        *_view_arguments(hand, intrinsics),
        float(config.front_tolerance_mm),
        float(config.silhouette_slack),
        float(config.silhouette_weight),
        geo.joint_centres.astype(np.int64),
        np.ascontiguousarray(start_joints, dtype=np.float64),
        np.asarray(start_w, dtype=np.float64),
        temporal_scale(config) if has_prev else np.zeros(0),
        np.asarray(dofs, dtype=np.float64),
        np.asarray(prev, dtype=np.float64) if has_prev else np.zeros(0),
        r,
        huber,
        samples,
        radii_s,
        offset,
        conflict,
        mm_per_px,
        excess,
    )
    return r, (dist, idx, w, nrm, huber, samples, mm_per_px, offset, conflict, excess)


@njit(cache=True)
def _residual_kernel(
    dist, huber_mm, c, radii, seg, mask, window, u0, v0, sil, fx, fy, cx, cy, width, height, tol, slack, sil_w,
    jc, start_joints, start_w, tscale, dofs, prev, r, huber, samples, radii_s, offset, conflict, mm_per_px, excess,
):  # fmt: skip
    n_p, n_c = dist.shape[0], c.shape[0]
    n_k = samples.shape[0]
    for i in range(n_p):
        a = abs(dist[i])
        huber[i] = 1.0 if a <= huber_mm else np.sqrt(huber_mm / (a if a > 1e-9 else 1e-9))
        r[i] = huber[i] * dist[i]
    for k in range(n_k):  # the samples: every centre, then every segment's midpoint
        if k < n_c:
            samples[k, 0], samples[k, 1], samples[k, 2] = c[k, 0], c[k, 1], c[k, 2]
            radii_s[k] = radii[k]
        else:
            s0, s1 = seg[k - n_c, 0], seg[k - n_c, 1]
            for a in range(3):
                samples[k, a] = 0.5 * (c[s0, a] + c[s1, a])
            radii_s[k] = 0.5 * (radii[s0] + radii[s1])
    _silhouette_kernel(samples, radii_s, mask, window, u0, v0, sil, fx, fy, cx, cy, width, height, tol, offset, conflict)
    for k in range(n_k):
        mm_per_px[k] = samples[k, 2] / fx
        # A sphere whose centre lies within its own radius of the silhouette still overlaps it (edge
        # erosion and dropout at fingertips would otherwise bend the last joints): the excess is pulled.
        gap = np.sqrt(offset[k, 0] * offset[k, 0] + offset[k, 1] * offset[k, 1])
        over = gap - radii_s[k] / mm_per_px[k] * slack
        excess[k] = (over if over > 0.0 else 0.0) / (gap if gap > 1e-9 else 1e-9)
        pull = excess[k] * mm_per_px[k]
        r[n_p + 2 * k] = sil_w * offset[k, 0] * pull
        r[n_p + 2 * k + 1] = sil_w * offset[k, 1] * pull
        r[n_p + 2 * n_k + k] = sil_w * conflict[k]
    p = n_p + 3 * n_k
    for j in range(jc.shape[0]):  # the network-joint prior
        for a in range(3):
            r[p + 3 * j + a] = (c[jc[j], a] - start_joints[j, a]) * start_w[j]
    p += 3 * jc.shape[0]
    for d in range(tscale.shape[0]):  # the temporal prior
        r[p + d] = tscale[d] * (dofs[d] - prev[d])


def residuals_reference(dofs, centres, model, hand, intrinsics, config, start_joints, start_w, prev):
    """:func:`residuals` as numpy expressions (the compiled pass's reference: the same values bit for bit)."""
    geo = _geometry(model)
    dist, idx, w, nrm = surface_distance(hand.points, centres, model.radii, geo)
    a = np.abs(dist)
    huber = np.where(a <= config.huber_mm, 1.0, np.sqrt(config.huber_mm / np.maximum(a, 1e-9)))
    samples, radii_s = model_samples(centres, model)
    offset, conflict = silhouette_terms(samples, radii_s, hand, intrinsics, config)
    mm_per_px = samples[:, 2] / intrinsics.fx
    # A sphere whose centre lies within its own radius of the silhouette still overlaps it (edge
    # erosion and dropout at fingertips would otherwise bend the last joints): the excess is pulled.
    gap = np.sqrt(offset[:, 0] ** 2 + offset[:, 1] ** 2)
    excess = np.maximum(gap - radii_s / mm_per_px * config.silhouette_slack, 0.0) / np.maximum(gap, 1e-9)
    sil = config.silhouette_weight * offset * (excess * mm_per_px)[:, None]
    prior = (centres[geo.joint_centres] - start_joints) * start_w[:, None]
    temporal = np.zeros(0) if prev is None else temporal_scale(config) * (dofs - prev)
    r = np.concatenate([huber * dist, sil.ravel(), config.silhouette_weight * conflict, prior.ravel(), temporal])
    return r, (dist, idx, w, nrm, huber, samples, mm_per_px, offset, conflict, excess)


def jacobian(centres_d, parts, model, intrinsics, config, start_w, has_prev):
    """``(R, N_DOF)`` Jacobian of :func:`residuals` from ``centres_d (N_DOF, n, 3)``, the centres'
    derivatives (:func:`~.fit_geometry.posed_centres`).  The dense form: the solver sums the
    normal equations row by row instead (:func:`normal_equations`), this is their reference."""
    geo = _geometry(model)
    dist, idx, w, nrm, huber, samples, mm_per_px, offset, conflict, excess = parts
    n_dof = len(centres_d)
    n_sil = len(samples)
    rows = len(dist) + 3 * n_sil + 3 * len(geo.joint_centres) + (n_dof if has_prev else 0)
    jac = np.zeros((rows, n_dof))
    # Data term: d(dist) = -n . sum_i w_i dc_i (the closest point moves with its block).
    dc = np.ascontiguousarray(centres_d)
    _data_jacobian_kernel(idx, w, nrm, huber, dc, jac)
    seg = geo.segments
    ds = np.concatenate([dc, 0.5 * (dc[:, seg[:, 0]] + dc[:, seg[:, 1]])], axis=1)  # (D, K, 3)
    z = samples[:, 2]
    fx, fy = intrinsics.fx, intrinsics.fy
    # (the slack's shrinking of the offset is left out: first order, as the pull's direction stays)
    pull = config.silhouette_weight * mm_per_px * (excess > 0) / z
    du = (fx * pull) * (ds[..., 0] - samples[:, 0] / z * ds[..., 2])
    dv = (fy * pull) * (ds[..., 1] - samples[:, 1] / z * ds[..., 2])
    p = len(dist)
    jac[p : p + 2 * n_sil : 2] = du.T
    jac[p + 1 : p + 2 * n_sil : 2] = dv.T
    p += 2 * n_sil
    jac[p : p + n_sil] = (config.silhouette_weight * (conflict < 0))[:, None] * ds[..., 2].T
    p += n_sil
    j_prior = dc[:, geo.joint_centres] * start_w[None, :, None]  # (D, 21, 3)
    jac[p : p + j_prior.shape[1] * 3] = j_prior.reshape(n_dof, -1).T
    p += j_prior.shape[1] * 3
    if has_prev:
        jac[p:] = np.diag(temporal_scale(config))
    return jac


@njit(cache=True)
def _data_jacobian_kernel(idx, w, nrm, huber, dc, jac):
    for i in range(idx.shape[0]):
        for d in range(dc.shape[0]):
            acc = 0.0
            for m in range(3):
                j = idx[i, m]
                acc += w[i, m] * (nrm[i, 0] * dc[d, j, 0] + nrm[i, 1] * dc[d, j, 1] + nrm[i, 2] * dc[d, j, 2])
            jac[i, d] = -huber[i] * acc


def normal_equations(centres_d, parts, r, model, intrinsics, config, start_w, has_prev):
    """``(N_DOF, N_DOF)`` ``J^T J`` and ``(N_DOF,)`` ``J^T r`` of :func:`jacobian` at residuals
    ``r``, summed row by row in one compiled pass (the rows a term leaves at zero skipped), without
    forming ``J``."""
    geo = _geometry(model)
    dist, idx, w, nrm, huber, samples, mm_per_px, offset, conflict, excess = parts
    n_dof = len(centres_d)
    hess = np.zeros((n_dof, n_dof))
    g = np.zeros(n_dof)
    _normal_kernel(
        idx,
        w,
        nrm,
        huber,
        np.ascontiguousarray(centres_d),
        geo.segments,
        samples,
        config.silhouette_weight * mm_per_px * (excess > 0),
        np.ascontiguousarray((conflict < 0) * config.silhouette_weight),
        float(intrinsics.fx),
        float(intrinsics.fy),
        geo.joint_centres.astype(np.int64),
        np.asarray(start_w, float),
        temporal_scale(config) if has_prev else np.zeros(0),
        np.asarray(r, float),
        hess,
        g,
    )
    return hess, g


@njit(cache=True)
def _normal_kernel(idx, w, nrm, huber, dc, seg, samples, pull, push, fx, fy, jc, start_w, tscale, r, hess, g):
    n_dof, n_c = dc.shape[0], dc.shape[1]
    row = np.zeros(n_dof)
    row2 = np.zeros(n_dof)
    ds = np.zeros((n_dof, 3))
    # Each centre moves with a few DOFs only (the global pose and its own digit's): a row is summed over
    # those, the DOFs no centre of it depends on give exact zeros, which the products would only add.
    moves = np.zeros((n_c, n_dof), np.bool_)
    for d in range(n_dof):
        for j in range(n_c):
            moves[j, d] = dc[d, j, 0] != 0.0 or dc[d, j, 1] != 0.0 or dc[d, j, 2] != 0.0
    used = np.empty(n_dof, np.int64)
    n_pts, n_s = idx.shape[0], samples.shape[0]
    for i in range(n_pts + n_s + jc.shape[0] + tscale.shape[0]):
        count = 1
        if i < n_pts:  # data: -huber n . sum_m w_m dc_m
            n_used = _union(moves, idx[i, 0], idx[i, 1], idx[i, 2], used)
            for u in range(n_used):
                d = used[u]
                acc = 0.0
                for m in range(3):
                    j = idx[i, m]
                    acc += w[i, m] * (nrm[i, 0] * dc[d, j, 0] + nrm[i, 1] * dc[d, j, 1] + nrm[i, 2] * dc[d, j, 2])
                row[d] = -huber[i] * acc
            ri = r[i]
        elif i < n_pts + n_s:  # a sample's silhouette pull (u, v) and depth push
            k = i - n_pts
            if pull[k] == 0.0 and push[k] == 0.0:
                continue
            if k < n_c:
                n_used = _union(moves, k, k, k, used)
            else:
                n_used = _union(moves, seg[k - n_c, 0], seg[k - n_c, 1], seg[k - n_c, 1], used)
            for u in range(n_used):
                d = used[u]
                for a in range(3):
                    if k < n_c:
                        ds[d, a] = dc[d, k, a]
                    else:
                        s0, s1 = seg[k - n_c, 0], seg[k - n_c, 1]
                        ds[d, a] = 0.5 * (dc[d, s0, a] + dc[d, s1, a])
            if pull[k] != 0.0:
                z = samples[k, 2]
                cu, cv_ = fx * pull[k] / z, fy * pull[k] / z
                for u in range(n_used):
                    d = used[u]
                    row[d] = cu * (ds[d, 0] - samples[k, 0] / z * ds[d, 2])
                    row2[d] = cv_ * (ds[d, 1] - samples[k, 1] / z * ds[d, 2])
                _accumulate(row, used, n_used, r[n_pts + 2 * k], hess, g)
                _accumulate(row2, used, n_used, r[n_pts + 2 * k + 1], hess, g)
            if push[k] == 0.0:
                continue
            for u in range(n_used):
                d = used[u]
                row[d] = push[k] * ds[d, 2]
            ri = r[n_pts + 2 * n_s + k]
        elif i < n_pts + n_s + jc.shape[0]:  # the network-joint prior, three rows
            j = i - n_pts - n_s
            n_used = _union(moves, jc[j], jc[j], jc[j], used)
            for a in range(3):
                for u in range(n_used):
                    d = used[u]
                    row[d] = start_w[j] * dc[d, jc[j], a]
                _accumulate(row, used, n_used, r[n_pts + 3 * n_s + 3 * j + a], hess, g)
            count = 0
        else:  # the temporal prior: diagonal
            d = i - n_pts - n_s - jc.shape[0]
            ri = r[n_pts + 3 * n_s + 3 * jc.shape[0] + d]
            hess[d, d] += tscale[d] * tscale[d]
            g[d] += tscale[d] * ri
            count = 0
        if count:
            _accumulate(row, used, n_used, ri, hess, g)
    for a in range(n_dof):
        for b in range(a):
            hess[a, b] = hess[b, a]


@njit(cache=True, inline="always")
def _union(moves, j0, j1, j2, used):
    """The DOFs that move any of centres ``j0, j1, j2`` into ``used``, ascending; their count."""
    n = 0
    for d in range(moves.shape[1]):
        if moves[j0, d] or moves[j1, d] or moves[j2, d]:
            used[n] = d
            n += 1
    return n


@njit(cache=True, inline="always")
def _accumulate(row, used, n_used, ri, hess, g):
    """hess += row row^T (its upper triangle), g += row ri, over the DOFs ``used[:n_used]`` (ascending)."""
    for x in range(n_used):
        a = used[x]
        ra = row[a]
        if ra == 0.0:
            continue
        g[a] += ra * ri
        for y in range(x, n_used):
            b = used[y]
            hess[a, b] += ra * row[b]


_LIMITED = np.isfinite(cv.DOF_LOWER[: cv.N_DOF]) & (np.arange(cv.N_DOF) >= cv.GLOBAL_ROTATION.stop)


def within_limits(dofs) -> np.ndarray:
    """``dofs`` with the wrist and digit angles clipped into their limits (the global pose is free)."""
    out = np.array(dofs, float)
    out[_LIMITED] = np.clip(out[_LIMITED], cv.DOF_LOWER[: cv.N_DOF][_LIMITED], cv.DOF_UPPER[: cv.N_DOF][_LIMITED])
    return out


def errors(dist, offset):
    """(E3D mm, E2D px) from the data distances and the samples' silhouette offsets."""
    e3d = float(np.mean(np.abs(dist))) if len(dist) else float("nan")
    return e3d, float(np.mean(np.sqrt(offset[:, 0] ** 2 + offset[:, 1] ** 2)))
