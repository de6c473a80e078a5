"""The sphere-mesh hand's geometry for the model fit: its blocks, the signed distance of points to
its surface (a numba kernel), the derivatives of its posed centres with respect to the DOFs (in
closed form from the kinematic chain) and its image silhouette for drawing.  The posed centres
are computed by a compiled pass of their own, the same chain as
:func:`~handfusion.hand.kinematics.forward_kinematics` for one pose (whose numpy per-call cost
was most of the fit's time; the tests hold the two equal).

The surface is exactly the union of the convex hulls of each block's spheres: capsules (two
spheres, cone-spheres) and wedges (three).  Everything here is batch-first over points and
centres; nothing depends on the observed depth (that is :mod:`.fit_energy`).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
from numba import njit

from ... import conventions as cv
from ...camera import CameraIntrinsics
from ...hand.model import LEVELS, PARENTS, HandModel


@dataclass(frozen=True)
class _Geometry:
    segments: np.ndarray  # (S, 2) centre indices: capsules and the wedges' edges, each once
    triangles: np.ndarray  # (T, 3) centre indices of the wedges
    samples: np.ndarray  # (K, n) weights: model samples (centres, segment midpoints) from the centres
    sample_owner: np.ndarray  # (K, n) bool: the centres each sample belongs to
    joint_centres: np.ndarray  # (21,) centre index of each H_D joint
    block_centres: np.ndarray  # (B,) every centre some block holds (each once)
    joint_dofs: np.ndarray  # (J,) the DOFs of the wrist and digits (each one rotation axis)
    joint_phalange: np.ndarray  # (J,) the phalange each turns
    joint_axis: np.ndarray  # (J,) its axis: 0 flexion (x), 1 abduction (z, after the flexion)
    moves: np.ndarray  # (J, n) bool: the centres each of those DOFs moves (its phalange's and below)


_GEOMETRY: weakref.WeakKeyDictionary[HandModel, _Geometry] = weakref.WeakKeyDictionary()


def _geometry(model: HandModel) -> _Geometry:
    known = _GEOMETRY.get(model)
    if known is not None:
        return known
    edges = set()
    for b in model.blocks:
        for i in range(len(b)):
            for j in range(i + 1, len(b)):
                edges.add(tuple(sorted((b[i], b[j]))))
    segments = np.array(sorted(edges), np.int64)
    triangles = np.array([b for b in model.blocks if len(b) == 3], np.int64).reshape(-1, 3)
    n = len(model.centre_names)
    mid = np.zeros((len(segments), n))
    mid[np.arange(len(segments)), segments[:, 0]] = 0.5
    mid[np.arange(len(segments)), segments[:, 1]] = 0.5
    samples = np.concatenate([np.eye(n), mid])
    # The kinematic chain: which DOF turns which phalange about which axis, and what moves with it.
    dofs = [i for i, d in enumerate(cv.DOFS[: cv.N_DOF]) if d.kind in ("flexion", "abduction")]
    phalange = np.array([cv.PHALANGE_INDEX[cv.DOFS[i].phalange] for i in dofs], np.int64)
    axis = np.array([0 if cv.DOFS[i].axis == "x" else 1 for i in dofs], np.int64)
    if np.any([cv.DOFS[i].axis not in ("x", "z") for i in dofs]):
        raise ValueError("the fit's DOFs turn a phalange about its x (flexion) or z (abduction) axis only")
    below = np.eye(len(cv.PHALANGES), dtype=bool)  # below[p, q]: q is p or hangs from it
    for q in range(len(cv.PHALANGES)):
        p = PARENTS[q]
        while p >= 0:
            below[p, q] = True
            p = PARENTS[p]
    moves = below[phalange][:, np.asarray(model.centre_phalange)]
    known = _Geometry(
        segments,
        triangles,
        samples,
        samples > 0,
        np.asarray(model.hd_centre_index),
        np.unique(np.concatenate([segments.ravel(), triangles.ravel()])),
        np.array(dofs, np.int64),
        phalange,
        axis,
        moves,
    )
    _GEOMETRY[model] = known
    return known


def wedge_normals(centres, radii, triangles) -> tuple[np.ndarray, np.ndarray]:
    """``(T, 2, 3)`` the unit normals of each wedge's two tangent planes (``n . c_i + r_i`` equal for
    its three spheres, one on each side of the centres' plane) and ``(T,)`` whether they exist (not
    where the centres lie on a line or one sphere reaches past the others' planes)."""
    c = np.ascontiguousarray(centres, dtype=np.float64)
    r = np.ascontiguousarray(radii, dtype=np.float64)
    tri = np.ascontiguousarray(triangles, dtype=np.int64)
    out = np.empty((len(tri), 2, 3))
    ok = np.empty(len(tri), np.bool_)
    _wedge_normals_kernel(c, r, tri, out, ok)
    return out, ok


@njit(cache=True)
def _wedge_normals_kernel(c, r, tri, out, ok):
    for k in range(tri.shape[0]):
        i0, i1, i2 = tri[k, 0], tri[k, 1], tri[k, 2]
        u0, u1, u2 = c[i1, 0] - c[i0, 0], c[i1, 1] - c[i0, 1], c[i1, 2] - c[i0, 2]
        v0, v1, v2 = c[i2, 0] - c[i0, 0], c[i2, 1] - c[i0, 1], c[i2, 2] - c[i0, 2]
        uu, uv, vv = u0 * u0 + u1 * u1 + u2 * u2, u0 * v0 + u1 * v1 + u2 * v2, v0 * v0 + v1 * v1 + v2 * v2
        gram = uu * vv - uv * uv
        good = gram > 1e-12 * uu * vv
        if not good:
            gram = 1.0
        d1, d2 = r[i0] - r[i1], r[i0] - r[i2]
        a, b = (d1 * vv - d2 * uv) / gram, (d2 * uu - d1 * uv) / gram
        n0, n1, n2 = a * u0 + b * v0, a * u1 + b * v1, a * u2 + b * v2  # in-plane: n . u = d1, n . v = d2
        nn = n0 * n0 + n1 * n1 + n2 * n2
        good = good and nn < 1.0
        m0, m1, m2 = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
        gamma = np.sqrt(max(1.0 - nn, 0.0)) / max(np.sqrt(m0 * m0 + m1 * m1 + m2 * m2), 1e-12)
        out[k, 0, 0], out[k, 0, 1], out[k, 0, 2] = n0 + gamma * m0, n1 + gamma * m1, n2 + gamma * m2
        out[k, 1, 0], out[k, 1, 1], out[k, 1, 2] = n0 - gamma * m0, n1 - gamma * m1, n2 - gamma * m2
        ok[k] = good


def surface_distance(points, centres, radii, geometry: _Geometry, cull: bool = True):
    """Signed distance ``(P,)`` mm of ``points (P, 3)`` to the sphere-mesh surface posed at
    ``centres (n, 3)``, and for each point its closest block: ``(P, 3)`` centre indices, ``(P, 3)``
    weights of those centres in the closest point, ``(P, 3)`` unit normal (from the surface out
    towards the point).

    Both exactly the convex hull of each block's spheres: capsules (cone-spheres) by the side line
    tangent to both spheres, or the nearer end sphere; wedges by the tangent plane on the point's
    side where the point's foot falls inside the triangle of tangent points (elsewhere the wedge's
    edges and spheres answer).  The weights locate the closest point along the block's centres
    (for the Jacobian: it moves with them).  ``cull`` skips the blocks whose bounding ball lies
    farther than the nearest sphere (the same answer, fewer blocks looked at; off: every block)."""
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    c = np.ascontiguousarray(centres, dtype=np.float64)
    r = np.ascontiguousarray(radii, dtype=np.float64)
    normals, ok = wedge_normals(c, r, geometry.triangles)
    out = np.empty(len(p))
    idx = np.empty((len(p), 3), np.int64)
    w = np.empty((len(p), 3))
    nrm = np.empty((len(p), 3))
    bound_centres = geometry.block_centres if cull else geometry.block_centres[:0]
    _distance_kernel(p, c, r, geometry.segments, geometry.triangles, normals, ok, bound_centres, out, idx, w, nrm)
    return out, idx, w, nrm


def near_surface(points, centres, radii, geometry: _Geometry, gate_mm: float) -> np.ndarray:
    """``(P,)`` bool: ``|surface_distance(points, ...)| <= gate_mm``, most points decided by their
    nearest sphere alone (a sphere lies in its blocks' hull, so a point within ``gate_mm`` of one
    is within it of the surface; and no point lies deeper inside than the largest radius, so for
    ``gate_mm`` at least that the lower side holds)."""
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    c = np.ascontiguousarray(centres, dtype=np.float64)
    r = np.ascontiguousarray(radii, dtype=np.float64)
    if gate_mm < r[geometry.block_centres].max():
        return np.abs(surface_distance(p, c, r, geometry)[0]) <= gate_mm
    bound = np.empty(len(p))
    _sphere_bound_kernel(p, c, r, geometry.block_centres, bound)
    near = bound <= gate_mm
    rest = np.flatnonzero(~near)
    if len(rest):
        near[rest] = surface_distance(p[rest], c, r, geometry)[0] <= gate_mm
    return near


@njit(cache=True)
def _sphere_bound_kernel(p, c, radii, centres, out):
    for i in range(p.shape[0]):
        best = np.inf
        for j in range(centres.shape[0]):
            q = centres[j]
            e0, e1, e2 = p[i, 0] - c[q, 0], p[i, 1] - c[q, 1], p[i, 2] - c[q, 2]
            best = min(best, np.sqrt(e0 * e0 + e1 * e1 + e2 * e2) - radii[q])
        out[i] = best


@njit(cache=True)
def _distance_kernel(p, c, radii, seg, tri, normals, ok, bound_centres, out, idx, w, nrm):
    n_seg, n_tri = seg.shape[0], tri.shape[0]
    # Per block, once per pose: the capsules' axes and cone angles, every block's bounding ball.
    axis = np.empty((n_seg, 3))
    length = np.empty(n_seg)
    sbs = np.empty(n_seg)
    cbs = np.empty(n_seg)
    ball = np.empty((n_seg + n_tri, 4))  # centre, radius
    for s in range(n_seg):
        a, b = seg[s, 0], seg[s, 1]
        d0, d1, d2 = c[b, 0] - c[a, 0], c[b, 1] - c[a, 1], c[b, 2] - c[a, 2]
        ln = max(np.sqrt(d0 * d0 + d1 * d1 + d2 * d2), 1e-9)
        length[s] = ln
        axis[s, 0], axis[s, 1], axis[s, 2] = d0 / ln, d1 / ln, d2 / ln
        # In the (axis, radial) plane the cone's side is the line tangent to both circles: its
        # outward normal (sin b, cos b) with sin b = (r_a - r_b) / L.
        sb = (radii[a] - radii[b]) / ln
        sbs[s] = sb
        cbs[s] = np.sqrt(1.0 - sb * sb) if abs(sb) < 1.0 else 0.0
        ball[s, 0], ball[s, 1], ball[s, 2] = 0.5 * (c[a, 0] + c[b, 0]), 0.5 * (c[a, 1] + c[b, 1]), 0.5 * (c[a, 2] + c[b, 2])
        ball[s, 3] = 0.5 * ln + max(radii[a], radii[b])
    for k in range(n_tri):
        m0 = (c[tri[k, 0], 0] + c[tri[k, 1], 0] + c[tri[k, 2], 0]) / 3.0
        m1 = (c[tri[k, 0], 1] + c[tri[k, 1], 1] + c[tri[k, 2], 1]) / 3.0
        m2 = (c[tri[k, 0], 2] + c[tri[k, 1], 2] + c[tri[k, 2], 2]) / 3.0
        rad = 0.0
        for j in range(3):
            q = tri[k, j]
            e0, e1, e2 = c[q, 0] - m0, c[q, 1] - m1, c[q, 2] - m2
            rad = max(rad, np.sqrt(e0 * e0 + e1 * e1 + e2 * e2) + radii[q])
        ball[n_seg + k, 0], ball[n_seg + k, 1], ball[n_seg + k, 2], ball[n_seg + k, 3] = m0, m1, m2, rad
    for i in range(p.shape[0]):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        # Every sphere lies in the hull of its blocks, so the nearest one bounds the answer: a
        # block whose bounding ball is farther (and outside it) cannot be the closest.
        bound = np.inf
        for j in range(bound_centres.shape[0]):
            q = bound_centres[j]
            e0, e1, e2 = px - c[q, 0], py - c[q, 1], pz - c[q, 2]
            bound = min(bound, np.sqrt(e0 * e0 + e1 * e1 + e2 * e2) - radii[q])
        best = np.inf
        for s in range(n_seg):
            b0, b1, b2 = px - ball[s, 0], py - ball[s, 1], pz - ball[s, 2]
            far = b0 * b0 + b1 * b1 + b2 * b2
            lim = max(bound, 0.0) + ball[s, 3]
            if far > lim * lim:
                continue
            a, b = seg[s, 0], seg[s, 1]
            e0, e1, e2 = axis[s, 0], axis[s, 1], axis[s, 2]
            r0, r1, r2 = px - c[a, 0], py - c[a, 1], pz - c[a, 2]
            y = r0 * e0 + r1 * e1 + r2 * e2  # along the axis from centre a
            o0, o1, o2 = r0 - y * e0, r1 - y * e1, r2 - y * e2
            rho = np.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
            inv = 1.0 / max(rho, 1e-9)
            u0, u1, u2 = o0 * inv, o1 * inv, o2 * inv
            # The point's foot on the side line at s = y cos b - rho sin b lies between the
            # tangent points for 0 <= s <= L cos b.
            sb, cb = sbs[s], cbs[s]
            if abs(sb) < 1.0:
                t = (y * cb - rho * sb) / (length[s] * cb)
            else:  # one sphere holds the other: the larger answers
                t = -1.0 if sb > 0 else 2.0
            if 0.0 <= t <= 1.0:
                dist = y * sb + rho * cb - radii[a]
                n0, n1, n2 = sb * e0 + cb * u0, sb * e1 + cb * u1, sb * e2 + cb * u2
            else:
                end = a if t < 0.0 else b
                t = 0.0 if t < 0.0 else 1.0
                q0, q1, q2 = px - c[end, 0], py - c[end, 1], pz - c[end, 2]
                qn = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
                dist = qn - radii[end]
                qi = 1.0 / max(qn, 1e-9)
                n0, n1, n2 = q0 * qi, q1 * qi, q2 * qi
            if dist < best:
                best = dist
                idx[i, 0], idx[i, 1], idx[i, 2] = a, b, b
                w[i, 0], w[i, 1], w[i, 2] = 1.0 - t, t, 0.0
                nrm[i, 0], nrm[i, 1], nrm[i, 2] = n0, n1, n2
        for k in range(n_tri):
            if not ok[k]:
                continue
            b0, b1, b2 = px - ball[n_seg + k, 0], py - ball[n_seg + k, 1], pz - ball[n_seg + k, 2]
            far = b0 * b0 + b1 * b1 + b2 * b2
            lim = max(bound, 0.0) + ball[n_seg + k, 3]
            if far > lim * lim:
                continue
            i0, i1, i2 = tri[k, 0], tri[k, 1], tri[k, 2]
            v0, v1, v2 = px - c[i0, 0], py - c[i0, 1], pz - c[i0, 2]
            # The tangent plane on the point's side: the larger signed distance of the two.
            side = 0
            h = normals[k, 0, 0] * v0 + normals[k, 0, 1] * v1 + normals[k, 0, 2] * v2 - radii[i0]
            h1 = normals[k, 1, 0] * v0 + normals[k, 1, 1] * v1 + normals[k, 1, 2] * v2 - radii[i0]
            if h1 > h:
                side, h = 1, h1
            if h >= best:
                continue
            n0, n1, n2 = normals[k, side, 0], normals[k, side, 1], normals[k, side, 2]
            # Barycentrics of the point's foot in the triangle of tangent points c_j + r_j n.
            t00, t01, t02 = c[i0, 0] + radii[i0] * n0, c[i0, 1] + radii[i0] * n1, c[i0, 2] + radii[i0] * n2
            e10 = c[i1, 0] + radii[i1] * n0 - t00
            e11 = c[i1, 1] + radii[i1] * n1 - t01
            e12 = c[i1, 2] + radii[i1] * n2 - t02
            e20 = c[i2, 0] + radii[i2] * n0 - t00
            e21 = c[i2, 1] + radii[i2] * n1 - t01
            e22 = c[i2, 2] + radii[i2] * n2 - t02
            q0, q1, q2 = px - t00, py - t01, pz - t02
            d00 = e10 * e10 + e11 * e11 + e12 * e12
            d01 = e10 * e20 + e11 * e21 + e12 * e22
            d11 = e20 * e20 + e21 * e21 + e22 * e22
            d20 = q0 * e10 + q1 * e11 + q2 * e12
            d21 = q0 * e20 + q1 * e21 + q2 * e22
            den = max(d00 * d11 - d01 * d01, 1e-9)
            bv = (d11 * d20 - d01 * d21) / den
            bw = (d00 * d21 - d01 * d20) / den
            bu = 1.0 - bv - bw
            if bu < 0.0 or bv < 0.0 or bw < 0.0:
                continue
            best = h
            idx[i, 0], idx[i, 1], idx[i, 2] = i0, i1, i2
            w[i, 0], w[i, 1], w[i, 2] = bu, bv, bw
            nrm[i, 0], nrm[i, 1], nrm[i, 2] = n0, n1, n2
        out[i] = best


def posed_centres(dofs, model: HandModel, derivatives: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """``(n, 3)`` mm the centres of ``model`` posed by ``dofs (N_DOF,)`` (as
    :func:`~handfusion.hand.kinematics.forward_kinematics` poses them, in one compiled pass) and,
    with ``derivatives``, ``(N_DOF, n, 3)`` their derivatives with respect to each DOF in closed
    form (mm per mm or per rad; else None).

    A translation moves every centre with it; the global rotation vector ``phi`` turns them about
    the wrist's translation with the angular velocity ``J_l(phi) e_k`` (the left Jacobian of the
    rotation's exponential); a joint angle turns every centre on its phalange and below about the
    phalange's origin, the axis being the parent frame's rest-rotated x (flexion) or that x-turned
    z (abduction, applied after the flexion in ``Rx Rz Ry``)."""
    geo = _geometry(model)
    dofs = np.asarray(dofs, float)
    if dofs.shape != (cv.N_DOF,):
        raise ValueError(f"posed_centres takes ({cv.N_DOF},) DOFs, got shape {dofs.shape}")
    padded = np.zeros(cv.N_DOF_WITH_TWIST + 1)
    padded[: cv.N_DOF] = dofs
    tables = _pose_tables(model)
    centres = np.empty((len(model.centre_phalange), 3))
    deriv = np.zeros((cv.N_DOF if derivatives else 0, len(centres), 3))
    _pose_kernel(padded, *tables, geo.joint_dofs, geo.joint_phalange, geo.joint_axis, geo.moves, centres, deriv)
    return centres, (deriv if derivatives else None)


_POSE_TABLES: weakref.WeakKeyDictionary[HandModel, tuple] = weakref.WeakKeyDictionary()


def _pose_tables(model: HandModel) -> tuple:
    """The model's kinematic tables as the pose kernel reads them (contiguous, cached per model)."""
    known = _POSE_TABLES.get(model)
    if known is None:
        table = np.full((len(cv.PHALANGES), 3), cv.N_DOF_WITH_TWIST, np.int64)  # padding: no DOF
        column = {"x": 0, "z": 1, "y": 2}  # Rx(flexion) Rz(abduction) Ry(twist)
        for i, d in enumerate(cv.DOFS):
            if d.kind in ("flexion", "abduction", "twist"):
                table[cv.PHALANGE_INDEX[d.phalange], column[d.axis]] = i
        known = (
            table,
            np.append(np.asarray(model.dof_signs, float), 0.0),
            np.ascontiguousarray(model.rest_rotations, dtype=np.float64),
            np.ascontiguousarray(model.rest_translations, dtype=np.float64),
            np.concatenate(LEVELS).astype(np.int64),
            np.asarray(PARENTS, np.int64),
            np.asarray(model.centre_phalange, np.int64),
            np.ascontiguousarray(model.centre_offsets, dtype=np.float64),
        )
        _POSE_TABLES[model] = known
    return known


@njit(cache=True)
def _pose_kernel(dofs, table, signs, rest_rot, rest_t, order, parents, cph, offsets, jd, jph, jaxis, moves, centres, deriv):
    n_ph = rest_rot.shape[0]
    rot = np.empty((n_ph, 3, 3))
    pos = np.empty((n_ph, 3))
    local = np.empty((3, 3))
    joint = np.empty((3, 3))
    glob = np.empty((3, 3))
    # The global rotation from its rotation vector (as the rotations module builds it).
    x, y, z = dofs[3], dofs[4], dofs[5]
    angle = np.sqrt(x * x + y * y + z * z)
    if angle < 1e-8:
        a, b = 1.0 - angle**2 / 6.0, 0.5 - angle**2 / 24.0
    else:
        a, b = np.sin(angle) / angle, (1.0 - np.cos(angle)) / angle**2
    glob[0, 0], glob[0, 1], glob[0, 2] = 1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y
    glob[1, 0], glob[1, 1], glob[1, 2] = b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x
    glob[2, 0], glob[2, 1], glob[2, 2] = b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)
    for o in range(order.shape[0]):
        p = order[o]
        fx = dofs[table[p, 0]] * signs[table[p, 0]]
        fz = dofs[table[p, 1]] * signs[table[p, 1]]
        fy = dofs[table[p, 2]] * signs[table[p, 2]]
        ca, sa, cb, sb, cc, sc = np.cos(fx), np.sin(fx), np.cos(fz), np.sin(fz), np.cos(fy), np.sin(fy)
        joint[0, 0], joint[0, 1], joint[0, 2] = cb * cc, -sb, cb * sc
        joint[1, 0], joint[1, 1], joint[1, 2] = ca * sb * cc + sa * sc, ca * cb, ca * sb * sc - sa * cc
        joint[2, 0], joint[2, 1], joint[2, 2] = sa * sb * cc - ca * sc, sa * cb, sa * sb * sc + ca * cc
        for i in range(3):
            for j in range(3):
                local[i, j] = rest_rot[p, i, 0] * joint[0, j] + rest_rot[p, i, 1] * joint[1, j] + rest_rot[p, i, 2] * joint[2, j]
        q = parents[p]
        for i in range(3):
            if q < 0:
                g0, g1, g2 = glob[i, 0], glob[i, 1], glob[i, 2]
                pos[p, i] = dofs[i] + g0 * rest_t[p, 0] + g1 * rest_t[p, 1] + g2 * rest_t[p, 2]
            else:
                g0, g1, g2 = rot[q, i, 0], rot[q, i, 1], rot[q, i, 2]
                pos[p, i] = pos[q, i] + g0 * rest_t[p, 0] + g1 * rest_t[p, 1] + g2 * rest_t[p, 2]
            for j in range(3):
                rot[p, i, j] = g0 * local[0, j] + g1 * local[1, j] + g2 * local[2, j]
    for k in range(cph.shape[0]):
        p = cph[k]
        for i in range(3):
            centres[k, i] = rot[p, i, 0] * offsets[k, 0] + rot[p, i, 1] * offsets[k, 1] + rot[p, i, 2] * offsets[k, 2] + pos[p, i]
    if deriv.shape[0] == 0:
        return
    for k in range(cph.shape[0]):
        for i in range(3):
            deriv[i, k, i] = 1.0
    # The global rotation: columns of J_l(phi) = I + A [phi]x + B [phi]x^2.
    if angle < 1e-6:
        fa, fb = 0.5 - angle**2 / 24.0, 1.0 / 6.0 - angle**2 / 120.0
    else:
        fa, fb = (1.0 - np.cos(angle)) / angle**2, (angle - np.sin(angle)) / angle**3
    for m in range(3):
        e0, e1, e2 = 1.0 if m == 0 else 0.0, 1.0 if m == 1 else 0.0, 1.0 if m == 2 else 0.0
        k0, k1, k2 = y * e2 - z * e1, z * e0 - x * e2, x * e1 - y * e0  # phi x e
        kk0, kk1, kk2 = y * k2 - z * k1, z * k0 - x * k2, x * k1 - y * k0  # phi x (phi x e)
        w0, w1, w2 = e0 + fa * k0 + fb * kk0, e1 + fa * k1 + fb * kk1, e2 + fa * k2 + fb * kk2
        for k in range(cph.shape[0]):
            r0, r1, r2 = centres[k, 0] - dofs[0], centres[k, 1] - dofs[1], centres[k, 2] - dofs[2]
            deriv[3 + m, k, 0] = w1 * r2 - w2 * r1
            deriv[3 + m, k, 1] = w2 * r0 - w0 * r2
            deriv[3 + m, k, 2] = w0 * r1 - w1 * r0
    # The joints: the axis in the parent's frame turned by the rest rotation, then by the flexion.
    for j in range(jd.shape[0]):
        d, p = jd[j], jph[j]
        q = parents[p]
        if jaxis[j] == 0:
            l0, l1, l2 = 1.0, 0.0, 0.0
        else:
            fx = dofs[table[p, 0]] * signs[table[p, 0]]
            l0, l1, l2 = 0.0, -np.sin(fx), np.cos(fx)
        r0 = rest_rot[p, 0, 0] * l0 + rest_rot[p, 0, 1] * l1 + rest_rot[p, 0, 2] * l2
        r1 = rest_rot[p, 1, 0] * l0 + rest_rot[p, 1, 1] * l1 + rest_rot[p, 1, 2] * l2
        r2 = rest_rot[p, 2, 0] * l0 + rest_rot[p, 2, 1] * l1 + rest_rot[p, 2, 2] * l2
        s = signs[d]
        if q < 0:
            w0 = s * (glob[0, 0] * r0 + glob[0, 1] * r1 + glob[0, 2] * r2)
            w1 = s * (glob[1, 0] * r0 + glob[1, 1] * r1 + glob[1, 2] * r2)
            w2 = s * (glob[2, 0] * r0 + glob[2, 1] * r1 + glob[2, 2] * r2)
        else:
            w0 = s * (rot[q, 0, 0] * r0 + rot[q, 0, 1] * r1 + rot[q, 0, 2] * r2)
            w1 = s * (rot[q, 1, 0] * r0 + rot[q, 1, 1] * r1 + rot[q, 1, 2] * r2)
            w2 = s * (rot[q, 2, 0] * r0 + rot[q, 2, 1] * r1 + rot[q, 2, 2] * r2)
        for k in range(cph.shape[0]):
            if moves[j, k]:
                a0, a1, a2 = centres[k, 0] - pos[p, 0], centres[k, 1] - pos[p, 1], centres[k, 2] - pos[p, 2]
                deriv[d, k, 0] = w1 * a2 - w2 * a1
                deriv[d, k, 1] = w2 * a0 - w0 * a2
                deriv[d, k, 2] = w0 * a1 - w1 * a0


def surface_distance_reference(points, centres, radii, geometry: _Geometry):
    """:func:`surface_distance`'s distance ``(P,)`` by brute force: the distance to each block's
    convex hull sampled as a dense set of interpolated spheres (a test reference, slow)."""
    p = np.asarray(points, float)
    c = np.asarray(centres, float)
    r = np.asarray(radii, float)
    t = np.linspace(0.0, 1.0, 41)
    seg = geometry.segments
    sc = (c[seg[:, 0], None] + t[None, :, None] * (c[seg[:, 1]] - c[seg[:, 0]])[:, None]).reshape(-1, 3)
    sr = (r[seg[:, 0], None] + t[None, :] * (r[seg[:, 1]] - r[seg[:, 0]])[:, None]).ravel()
    g = np.linspace(0.0, 1.0, 31)
    bu, bv = np.meshgrid(g, g, indexing="ij")
    keep = bu + bv <= 1.0 + 1e-12
    bary = np.stack([1.0 - bu[keep] - bv[keep], bu[keep], bv[keep]], axis=1)  # (B, 3)
    tri = geometry.triangles
    tc = np.einsum("bj,tjk->tbk", bary, c[tri]).reshape(-1, 3)
    tr = np.einsum("bj,tj->tb", bary, r[tri]).ravel()
    allc, allr = np.concatenate([sc, tc]), np.concatenate([sr, tr])
    # The hull of spheres is at least as far out as each interpolated sphere (equal on faces).
    return np.min(np.linalg.norm(p[:, None, :] - allc[None], axis=2) - allr[None], axis=1)


def model_silhouette(centres, model: HandModel, intrinsics: CameraIntrinsics, per_segment: int = 6):
    """``(K, 3)`` image discs ``(u, v, radius px)`` whose union is the model's silhouette (spheres
    interpolated along every block's edges), for drawing."""
    geo = _geometry(model)
    c = np.asarray(centres, float)
    t = np.linspace(0.0, 1.0, per_segment)[None, :, None]
    a, b = c[geo.segments[:, 0]][:, None], c[geo.segments[:, 1]][:, None]
    ra, rb = model.radii[geo.segments[:, 0]][:, None], model.radii[geo.segments[:, 1]][:, None]
    pts = (a + t * (b - a)).reshape(-1, 3)
    rad = (ra + t[..., 0] * (rb - ra)).ravel()
    if len(geo.triangles):
        tri = c[geo.triangles].mean(axis=1)
        pts = np.concatenate([pts, tri])
        rad = np.concatenate([rad, model.radii[geo.triangles].mean(axis=1)])
    uv = intrinsics.project(pts)
    with np.errstate(invalid="ignore", divide="ignore"):
        r_px = intrinsics.fx * rad / pts[:, 2]
    return np.column_stack([uv, r_px])
