"""Hand localisation in a depth frame and the metric-cube crop the network sees.

Localisation without a prior: the closest connected blob within the working range (pixels joined
only across depth steps below a threshold), its forearm cut at the wrist (the blob's long axis;
the hand is the end away from the image border, else the wider end), centre = mean of the hand
part.  With a prior (the previous pose): the palm centre of that pose.

The crop: a cube of ``cube_mm`` (250 mm) about the centre, its front face resampled (nearest
pixel) to ``size x size`` (128) with depth normalised to ``[-1, 1]`` across the cube (1 = nothing
/ behind the cube), and the observed 3D points at the output resolution (``size / 4``).
Camera frame: x right, y down, z forward, mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import ndimage

from ...camera import CameraIntrinsics
from .crop_kernels import crop_kernel, dilate8, jumps_kernel, label8, label_stats, median, percentile, settle

#: H_D joints whose mean with the wrist gives the palm centre (Eq. 4 within ~2 mm).
_MCPS = (5, 9, 13, 17)


def palm_centre_from_joints(joints) -> np.ndarray:
    """``(..., 3)`` mm: the middle of the palm from H_D joints ``(..., 21, 3)``.

    Half the wrist plus half the mean of the four finger MCPs; on the simulator's hands this is
    within about 2 mm of Eq. (4) (:func:`handfusion.hand.mapping.palm_centre`), which needs H_G.
    """
    j = np.asarray(joints, float)
    return 0.5 * j[..., 0, :] + 0.5 * j[..., list(_MCPS), :].mean(axis=-2)


@dataclass(frozen=True)
class CropConfig:
    """Crop geometry: cube side (mm), network input side and output-map side (pixels)."""

    cube_mm: float = 250.0
    size: int = 128
    out_size: int = 32

    @property
    def half_mm(self) -> float:
        return 0.5 * self.cube_mm


@dataclass(frozen=True)
class Crop:
    """One crop.

    Attributes:
        centre: ``(3,)`` mm, the cube's centre (camera frame).
        image: ``(S, S)`` float32 network input, depth normalised to ``[-1, 1]`` across the cube.
        points: ``(s, s, 3)`` float32 mm, observed points relative to ``centre`` (output grid).
        valid: ``(s, s)`` bool, output pixels with depth inside the cube.
        scale_px: ``(2,)`` image pixels per unit of normalised crop coordinate (u, v).
        centre_px: ``(2,)`` the centre's image position ``(u, v)``.
    """

    centre: np.ndarray
    image: np.ndarray
    points: np.ndarray
    valid: np.ndarray
    scale_px: np.ndarray
    centre_px: np.ndarray

    def grid_from_pixels(self, uv, grid_size: int) -> np.ndarray:
        """``(..., 2)`` continuous ``(column, row)`` of image pixels ``uv (..., 2)`` in a grid of ``grid_size``."""
        a = (np.asarray(uv, float) - self.centre_px) / self.scale_px
        return (a + 1.0) * (0.5 * grid_size) - 0.5


def crop_hand(depth_mm: np.ndarray, intrinsics: CameraIntrinsics, centre, config: CropConfig = CropConfig()) -> Crop:
    """Crop ``depth_mm (H, W)`` (mm, 0 = no data) to the cube about ``centre (3,)`` mm (z > 0)."""
    c = np.asarray(centre, float)
    if c.shape != (3,) or not np.all(np.isfinite(c)) or c[2] <= 1.0:
        raise ValueError(f"crop centre must be a finite (3,) point in front of the camera, got {centre}")
    h = config.half_mm
    centre_px = np.array([intrinsics.fx * c[0] / c[2] + intrinsics.cx, intrinsics.fy * c[1] / c[2] + intrinsics.cy])
    scale_px = np.array([intrinsics.fx * h / c[2], intrinsics.fy * h / c[2]])
    depth_mm = np.asarray(depth_mm)
    if depth_mm.ndim != 2 or depth_mm.shape[0] < intrinsics.height or depth_mm.shape[1] < intrinsics.width:
        raise ValueError(f"depth must be an image of at least {intrinsics.shape}, got shape {depth_mm.shape}")
    if not depth_mm.dtype.isnative:
        depth_mm = depth_mm.astype(depth_mm.dtype.newbyteorder("="))
    image = np.empty((config.size, config.size), np.float32)
    points = np.empty((config.out_size, config.out_size, 3), np.float32)
    valid = np.empty((config.out_size, config.out_size), np.bool_)
    i = intrinsics
    camera = np.array([i.fx, i.fy, i.cx, i.cy, i.width, i.height], float)
    crop_kernel(depth_mm, centre_px, scale_px, c, float(h), camera, image, points, valid)
    return Crop(c, image, points, valid, scale_px, centre_px)


# --------------------------------------------------------------------------- localisation


@dataclass(frozen=True)
class LocaliserConfig:
    """Blob localisation settings (mm unless said).

    Attributes:
        min_depth_mm, max_depth_mm: working range; other depths are ignored.
        bands_mm: a connected surface larger than ``max_area_mm2`` (a body joined by the arm) is cut
            to ``[its closest, closest + band]``, the bands tried in turn until a hand-sized part appears.
        step_mm, step_footprints: neighbouring grid pixels further apart in depth than
            ``max(step_mm, step_footprints x the grid pixel's footprint z * step / f)`` are not
            connected (the footprint grows with depth: 4 mm at 0.5 m on a 640-wide camera, 16 mm at 2 m
            on a 512-wide one).
        min_area_mm2, max_area_mm2: metric area a hand (+ forearm) blob should have.
        wall_area_mm2: a surface still larger than this in the narrowest band is no hand (a wall);
            planes covering more than this (desk, wall, the front of a torso) are removed first.
        plane_tolerance_mm, plane_tolerance_share: a pixel within ``tol + share x z`` of such a plane
            lies on it.
        max_planes: planes removed at most.
        hand_length_mm: how much of the blob from its hand end is kept (the cut at the wrist).
        min_width_mm: a blob narrower than this across its long axis is no hand.
        hand_area_mm2: the seen area of a typical hand (the hand-likeness score's reference).
        max_blobs: surfaces examined at most, nearest first.
        target_width_px: the frame is subsampled to about this width for the search.
    """

    min_depth_mm: float = 150.0
    max_depth_mm: float = 2000.0
    bands_mm: tuple[float, ...] = (200.0, 150.0, 110.0)
    step_mm: float = 20.0
    step_footprints: float = 3.0
    min_area_mm2: float = 2500.0
    max_area_mm2: float = 60000.0
    wall_area_mm2: float = 150000.0
    plane_tolerance_mm: float = 8.0
    plane_tolerance_share: float = 0.01
    max_planes: int = 2
    hand_length_mm: float = 190.0
    min_width_mm: float = 20.0
    hand_area_mm2: float = 12000.0
    max_blobs: int = 8
    target_width_px: int = 160


@dataclass(frozen=True)
class CropPrior:
    """Where an external source (the IMU arm chain inside the tracker) predicts the hand, camera frame.

    Attributes:
        wrist_mm: ``(3,)`` mm, the predicted wrist (H_D joint 0).
        hand_rotation: ``(3, 3)`` or None, columns the hand frame's axes in the camera frame (+Y from
            the wrist to the fingers, +Z out of the palm; as ``forward_kinematics(...).rotations[HAND]``);
            the palm centre is then placed from the wrist with the template hand's offset; without it the
            wrist itself is the predicted centre (and ``radius_mm`` should cover the 40 mm to the palm).
        radius_mm: how far (mm) the true palm centre may lie from the predicted one (about 2-3 sigma of
            the chain's wrist error).
    """

    wrist_mm: np.ndarray
    hand_rotation: np.ndarray | None = None
    radius_mm: float = 100.0

    def __post_init__(self):
        w = np.array(self.wrist_mm, float).reshape(-1)
        if w.shape != (3,) or not np.all(np.isfinite(w)):
            raise ValueError(f"CropPrior.wrist_mm must be a finite (3,) point in mm, got {self.wrist_mm}")
        w.setflags(write=False)
        object.__setattr__(self, "wrist_mm", w)
        if self.hand_rotation is not None:
            r = np.array(self.hand_rotation, float)
            if r.shape != (3, 3) or not np.all(np.isfinite(r)):
                raise ValueError(f"CropPrior.hand_rotation must be a finite (3, 3) matrix, got shape {r.shape}")
            r.setflags(write=False)
            object.__setattr__(self, "hand_rotation", r)
        if not (np.isfinite(self.radius_mm) and self.radius_mm > 0):
            raise ValueError(f"CropPrior.radius_mm must be positive, got {self.radius_mm}")

    @property
    def palm_mm(self) -> np.ndarray:
        """``(3,)`` mm: the predicted palm centre."""
        if self.hand_rotation is None:
            return self.wrist_mm.copy()
        return self.wrist_mm + self.hand_rotation @ _palm_in_hand_frame()

    def mirrored(self) -> CropPrior:
        """The prior in the image mirrored left to right (``x -> -x``), where a left hand is estimated."""
        f = np.diag([-1.0, 1.0, 1.0])
        rot = None if self.hand_rotation is None else f @ self.hand_rotation @ f
        return CropPrior(f @ self.wrist_mm, rot, self.radius_mm)


@lru_cache(maxsize=1)
def _palm_in_hand_frame() -> np.ndarray:
    """``(3,)`` mm: the template hand's palm centre (:func:`palm_centre_from_joints`) in its hand frame
    (at rest the hand frame is the camera's and the wrist at the origin)."""
    from ... import conventions as cv
    from ...hand.kinematics import forward_kinematics
    from ...hand.model import default_hand

    kin = forward_kinematics(np.zeros(cv.N_DOF), default_hand())
    rot = kin.rotations[cv.HAND]
    return rot.T @ (palm_centre_from_joints(kin.joints) - kin.joints[0])


@dataclass(frozen=True)
class Blob:
    """A hand-like surface: ``centre (3,)`` mm (its likelier hand end), the ``mask (h, w)`` of the
    blob on the subsampled grid and its ``step`` (pixels of the frame per grid pixel), ``area_mm2``;
    ``candidates``: ``(3,)`` centres, the likelier hand end first and, for a long blob (hand +
    forearm) whose hand end is not certain, the other end; ``scores``: the hand-likeness of each
    (higher is likelier; the blobs of :func:`locate_hands` come in the order of their best)."""

    centre: np.ndarray
    mask: np.ndarray
    step: int
    area_mm2: float
    candidates: tuple = ()
    scores: tuple = ()


def locate_hand(
    depth_mm: np.ndarray,
    intrinsics: CameraIntrinsics,
    config: LocaliserConfig = LocaliserConfig(),
    exclude: tuple = (),
    near=None,
    near_radius_mm: float = 100.0,
) -> Blob | None:
    """The likeliest hand blob of :func:`locate_hands`, None if none."""
    blobs = locate_hands(depth_mm, intrinsics, config, exclude, near, near_radius_mm)
    return blobs[0] if blobs else None


def locate_hands(
    depth_mm: np.ndarray,
    intrinsics: CameraIntrinsics,
    config: LocaliserConfig = LocaliserConfig(),
    exclude: tuple = (),
    near=None,
    near_radius_mm: float = 100.0,
) -> list[Blob]:
    """Hand-like blobs in ``depth_mm (H, W)`` mm, the likeliest first, each with its forearm cut off.

    On a grid subsampled to about ``target_width_px``: pixels in the working range; large planes
    (desk, wall, a torso's front) removed (RANSAC); surfaces split at depth jumps; a surface larger
    than a hand cut to its closest depth band; each blob's hand end found (:func:`_cut_at_wrist`: the
    end away from where the blob continues — the image border, a surface too near the camera, the rest
    of the body it was cut from, a plane it meets without a depth jump — else the nearer or the wider end); each end scored by hand-likeness (the hand
    part's metric area against ``hand_area_mm2``, a blob continuing as an arm, nearness).  ``near
    (3,)`` mm (a prior palm centre) favours blobs within about ``near_radius_mm`` of it.
    ``exclude``: blobs found before to leave out.
    """
    step = max(1, int(round(intrinsics.width / config.target_width_px)))
    d = np.asarray(depth_mm, np.float32)[step // 2 :: step, step // 2 :: step]
    d = np.where(np.isfinite(d), d, 0.0).astype(np.float32)
    ok = (d >= config.min_depth_mm) & (d <= config.max_depth_mm)
    if int(ok.sum()) < 20:
        return []
    xs, ys = _grid_slopes(intrinsics, step, d.shape)
    points = np.stack([d * xs, d * ys, d], axis=-1)
    px_area = (step / intrinsics.fx) * (step / intrinsics.fy)  # mm^2 per grid pixel at z = 1 mm, times z^2
    on_plane = _planes(points, ok, px_area, config)
    edge = _jumps(d, ok, step / min(intrinsics.fx, intrinsics.fy), config)
    usable = ok & ~on_plane & ~edge
    for other in exclude:
        if other.step == step and other.mask.shape == usable.shape:
            usable &= ~ndimage.binary_dilation(other.mask, iterations=2)
    too_near = (d > 0) & (d < config.min_depth_mm)
    frame = np.zeros_like(ok)
    frame[[0, -1], :] = frame[:, [0, -1]] = True
    regions = _regions(d, usable, px_area, config)
    if not regions:
        return []
    z_near = min(r[2] for r in regions)
    near = None if near is None else np.asarray(near, float)
    # Where a blob continues (dilated once here; the masks a blob's pixels touch): the image border
    # and surfaces too near, the rest of the surface a blob was cut from, then a plane it meets
    # without a depth jump (an arm at the torso's front).
    strong = dilate8(frame | too_near)
    weak = dilate8(on_plane & ~edge)
    blobs = []
    for region, parent, z_med, area in regions:
        rest = parent & ~region
        touch = strong | dilate8(rest) if rest.any() else strong
        cut = _cut_at_wrist(points, region, (touch, weak), px_area, config)
        if cut is None:
            continue
        centres, hand_areas, attached = cut
        scores = []
        for k, (c, a) in enumerate(zip(centres, hand_areas)):
            s = -abs(np.log(max(a, 1.0) / config.hand_area_mm2)) + 0.7 * attached - 1.0 * k
            s -= (z_med - z_near) / 250.0  # nearer is likelier (the hand reaches out; things behind it are far)
            if near is not None:
                s -= min((np.linalg.norm(c - near) / near_radius_mm) ** 2, 25.0)
            scores.append(float(s))
        blobs.append(Blob(centres[0], region, step, float(area), tuple(centres), tuple(scores)))
    blobs.sort(key=lambda b: -max(b.scores))
    return blobs


@lru_cache(maxsize=8)
def _grid_slopes(intrinsics: CameraIntrinsics, step: int, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """``(h, w)`` x/z and y/z of the rays through the search grid's pixels (every ``step``-th of the
    frame from ``step // 2``), kept per camera: the same for every frame."""
    h, w = shape
    vs, us = np.meshgrid(np.arange(h) * step + step // 2, np.arange(w) * step + step // 2, indexing="ij")
    xs, ys = intrinsics.ray_slopes(us, vs)
    xs.setflags(write=False)
    ys.setflags(write=False)
    return xs, ys


def _planes(points, ok, px_area: float, config: LocaliserConfig) -> np.ndarray:
    """``(h, w)`` bool: grid pixels on a plane larger than ``wall_area_mm2`` (RANSAC, seeded, vectorised
    over hypotheses and points; up to ``max_planes`` planes)."""
    on_plane = np.zeros(ok.shape, bool)
    rng = np.random.default_rng(0)  # the same frame gives the same planes
    flat = points.reshape(-1, 3)
    for _ in range(config.max_planes):
        idx = np.flatnonzero(ok & ~on_plane)
        if len(idx) < 60 or float((flat[idx, 2] ** 2).sum()) * px_area < config.wall_area_mm2:
            break
        sub = flat[idx[rng.integers(0, len(idx), min(len(idx), 1000))]]
        tol = config.plane_tolerance_mm + config.plane_tolerance_share * sub[:, 2]
        weight = sub[:, 2] ** 2 * px_area * (len(idx) / len(sub))  # each sampled point's share of the area
        tri = sub[rng.integers(0, len(sub), (48, 3))]
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(normal, axis=1)
        good = norm > 1e-6
        if not good.any():
            break
        normal = normal[good] / norm[good, None]
        offset = np.einsum("kj,kj->k", normal, tri[good, 0])
        inlier = np.abs(sub @ normal.T - offset) < tol[:, None]
        best = int(np.argmax(weight @ inlier))
        inl = inlier[:, best]
        if float(weight[inl].sum()) < config.wall_area_mm2 or inl.sum() < 3:
            break
        # Least squares on the inliers, then every pixel within tolerance of that plane.
        q = sub[inl]
        m = q.mean(0)
        n = np.linalg.svd(q - m, full_matrices=False)[2][2]
        dist = np.abs((points - m) @ n)
        plane = ok & ~on_plane & (dist < config.plane_tolerance_mm + config.plane_tolerance_share * points[..., 2])
        if float((points[..., 2][plane] ** 2).sum()) * px_area < config.wall_area_mm2:
            break
        on_plane |= plane
    return on_plane


def _jumps(d, ok, footprint_per_mm: float, config: LocaliserConfig) -> np.ndarray:
    """``(h, w)`` bool: the farther pixel of each 4-neighbour pair further apart in depth than the
    threshold ``max(step_mm, step_footprints x footprint x the nearer depth)`` (so the nearer surface
    keeps its silhouette); pixels outside ``ok`` take part in no pair."""
    edge = np.zeros(ok.shape, np.bool_)
    jumps_kernel(
        np.ascontiguousarray(d, np.float32),
        np.ascontiguousarray(ok),
        np.float32(config.step_mm),
        np.float32(config.step_footprints * footprint_per_mm),
        edge,
    )
    return edge


def _regions(d, usable, px_area: float, config: LocaliserConfig) -> list:
    """``[(mask, parent mask, median depth, area mm^2)]``: hand-sized connected surfaces, a larger
    surface cut to its closest depth band (its ``parent`` is the whole surface)."""
    labels, n = label8(usable)
    if n == 0:
        return []
    counts, areas, means = label_stats(d, labels, n, px_area)
    keep = np.flatnonzero((areas >= config.min_area_mm2) & (counts >= 8))
    keep = keep[np.argsort(means[keep])][: config.max_blobs]
    out = []
    for k in keep:  # a few surfaces, each on its bounding box
        comp = labels == k + 1
        if areas[k] <= config.max_area_mm2:
            out.append((comp, comp, median(d[comp]), float(areas[k])))
            continue
        if areas[k] <= config.wall_area_mm2:
            # Whole, too (an arm rising towards the camera is nearer than its hand: the band would
            # keep the arm); its hand end is the one away from where it leaves the image.
            out.append((comp, comp, median(d[comp]), float(areas[k])))
        values = d[comp]
        z_floor = float(np.partition(values, 5)[5])
        fallback = None
        for band in config.bands_mm:  # narrower bands split a hand from a body joined by the arm
            sub = comp & (d <= z_floor + band)
            lab, m = label8(sub)
            if m == 0:
                break
            c, a, mean_z = label_stats(d, lab, m, px_area)
            fit = np.flatnonzero((a >= config.min_area_mm2) & (a <= config.max_area_mm2) & (c >= 8))
            if len(fit):
                for j in fit[np.argsort(mean_z[fit])][:2]:
                    part = lab == j + 1
                    out.append((part, comp, median(d[part]), float(a[j])))
                break
            big = int(np.argmax(a))
            fallback = (lab == big + 1, float(a[big]))
        else:
            if fallback is not None and fallback[1] <= config.wall_area_mm2:
                out.append((fallback[0], comp, median(d[fallback[0]]), fallback[1]))
    return out


def _cut_at_wrist(points, blob, attach, px_area: float, config: LocaliserConfig):
    """``(centres, hand areas mm^2, attached)`` of the hand part of ``blob (h, w)``, or None.

    The blob's long axis (PCA) runs from hand to forearm.  ``attach``: ``(h, w)`` masks of the pixels
    next to where the blob continues, the stronger first (the image border, surfaces too near and the rest of the body
    it was cut from; then planes met without a depth jump); the end touching it
    is the arm, the other the hand (``attached`` True), measured along the line from there to the
    blob's furthest point; without that, along the long axis, the nearer end (by 60 mm or more: a
    free arm recedes behind its hand), else the wider end is likelier.  A long
    blob gives both ends, the likelier first, then its nearest part (points within 60 mm of its 5th
    depth percentile) where that is more than 60 mm from both (a hand reaching out in front of its
    arm, a held rod across it); a blob no longer than a hand one candidate."""
    p = points[blob].astype(float)
    # A large blob (a body) is read on every k-th of its pixels (each counting k pixels' area).
    k = max(1, -(-len(p) // 1500))
    p = p[::k]
    px_area = px_area * k
    mean = p.mean(0)
    q = p - mean
    _, _, vt = np.linalg.svd(q, full_matrices=False)
    t = q @ vt[0]
    side = q @ vt[1]
    across = percentile(side, [2, 98])
    if across[1] - across[0] < config.min_width_mm:
        return None  # a line or a strip, not a hand
    span = t.max() - t.min()
    if span <= config.hand_length_mm + 30.0:  # a hand alone (touching the border: cut by it, no arm evidence)
        c = _settle(p, config)
        return None if c is None else ([c], [_area(p, px_area)], False)
    lo, hi = t < t.min() + 60.0, t > t.max() - 60.0
    attached, palm = False, None
    for source in attach:  # the strong evidence (border, too near, cut from a body) first, then planes
        touch = source[blob][::k]
        a_lo, a_hi = int((touch & lo).sum()), int((touch & hi).sum())
        attached = max(a_lo, a_hi) >= 2 and min(a_lo, a_hi) * 3 <= max(a_lo, a_hi)
        if attached or max(a_lo, a_hi) >= 2:
            break  # clear, or both ends continue: weaker evidence cannot overrule it
    if attached:
        # The hand is the part furthest from where the arm continues: measure along the line from
        # there to the furthest point (not the long axis, which a held object across the hand turns).
        root = p[touch & (hi if a_hi > a_lo else lo)].mean(0)
        far = p[int(np.argmax(np.sum((p - root) ** 2, axis=1)))]
        axis = (far - root) / max(np.linalg.norm(far - root), 1e-6)
        t = (p - root) @ axis
        hand_at_low = False
        palm = _palm_past_wrist(p, t, axis, config)
        palm = None if palm is None else (palm[0], _area(p[palm[1]], px_area))
    elif abs(p[lo, 2].mean() - p[hi, 2].mean()) > 60.0:
        hand_at_low = p[lo, 2].mean() < p[hi, 2].mean()  # a free arm recedes from the camera behind its hand
    else:
        far_lo, far_hi = t < t.min() + 100.0, t > t.max() - 100.0
        width_lo = np.ptp(side[far_lo]) if far_lo.sum() > 2 else 0.0
        width_hi = np.ptp(side[far_hi]) if far_hi.sum() > 2 else 0.0
        hand_at_low = width_lo >= width_hi
    ends = [t <= t.min() + config.hand_length_mm, t >= t.max() - config.hand_length_mm]
    if not hand_at_low:
        ends.reverse()
    out = [(c, _area(p[e], px_area)) for c, e in ((_settle(p[e], config), e) for e in ends) if c is not None]
    if attached and palm is not None and (not out or np.linalg.norm(palm[0] - out[0][0]) > 40.0):
        out.insert(0, palm)  # something touches the hand beyond it (an object, a box on the desk)
    # The nearest part too, last: a hand reaching out in front of its arm (a T of arm, held object
    # and body where neither end is the hand).
    front = p[:, 2] <= percentile(p[:, 2], 5) + 60.0
    c = _settle(p[front], config)
    if c is not None and all(np.linalg.norm(c - o) > 60.0 for o, _ in out):
        out.append((c, _area(p[front], px_area)))
    if not out:
        return None
    return [c for c, _ in out], [a for _, a in out], attached


def _palm_past_wrist(p, t, axis, config: LocaliserConfig, bin_mm: float = 20.0):
    """``(centre, mask of p)`` of the palm where an arm measured along ``t`` (mm from where it continues,
    ``p (n, 3)`` its points) first widens to 1.4 times its forearm's width, or None.  The far end
    of the blob is not the hand when something touches the hand beyond it."""
    side_axis = np.cross(axis, [0.0, 0.0, 1.0])
    if np.linalg.norm(side_axis) < 0.2:
        return None  # the arm points at the camera: no width profile
    side = p @ (side_axis / np.linalg.norm(side_axis))
    bins = np.floor(t / bin_mm).astype(np.intp)
    bins -= bins.min()
    n = int(bins.max()) + 1
    if n < 8:
        return None
    lo = np.full(n, np.inf)
    hi = np.full(n, -np.inf)
    np.minimum.at(lo, bins, side)
    np.maximum.at(hi, bins, side)
    width = np.where(hi >= lo, hi - lo, 0.0)
    arm = median(width[1:5])  # the forearm next to where it continues
    if not arm > config.min_width_mm:
        return None
    wide = np.flatnonzero((width > 1.4 * arm) & (np.arange(n) >= 5))
    if not len(wide):
        return None
    start = wide[0] * bin_mm + t.min()
    part = (t >= start - 20.0) & (t <= start + 110.0)
    c = _settle(p[part], config)
    return None if c is None else (c, part)


def _area(p: np.ndarray, px_area: float) -> float:
    return float((p[:, 2] ** 2).sum() * px_area)


def _settle(p: np.ndarray, config: LocaliserConfig) -> np.ndarray | None:
    """The mean of the densest part of the points ``p (n, 3)``, pushed 10 mm into the hand."""
    return settle(p, 0.5 * config.hand_length_mm, 10.0)  # the palm's middle lies behind its visible surface


def settle_near(
    depth_mm: np.ndarray, intrinsics: CameraIntrinsics, point, radius_mm: float, config: LocaliserConfig = LocaliserConfig()
) -> np.ndarray | None:
    """``(3,)`` mm: the centre of the observed surface within ``radius_mm`` of ``point (3,)`` mm (a
    prior palm centre: the IMU arm chain's), or None when too little of it is seen there (under
    ``min_area_mm2``: the hand is hidden or out of view)."""
    c = np.asarray(point, float)
    if c.shape != (3,) or not np.all(np.isfinite(c)) or c[2] <= 50.0 or not radius_mm > 0:
        return None
    step = max(1, int(round(intrinsics.width / config.target_width_px)))
    u, v = intrinsics.project(c)
    ru, rv = intrinsics.fx * radius_mm / c[2], intrinsics.fy * radius_mm / c[2]
    u0, u1 = int(np.clip(np.floor(u - ru), 0, intrinsics.width)), int(np.clip(np.ceil(u + ru) + 1, 0, intrinsics.width))
    v0, v1 = int(np.clip(np.floor(v - rv), 0, intrinsics.height)), int(np.clip(np.ceil(v + rv) + 1, 0, intrinsics.height))
    if u1 <= u0 or v1 <= v0:
        return None
    z = np.asarray(depth_mm, np.float32)[v0:v1:step, u0:u1:step]
    xs, ys = intrinsics.ray_slopes(np.arange(u0, u1, step), np.arange(v0, v1, step))
    p = np.stack([z * xs[None, :], z * ys[:, None], z], axis=-1).reshape(-1, 3)
    p = p[(p[:, 2] >= config.min_depth_mm) & (p[:, 2] <= config.max_depth_mm)]
    # The hand is the nearest surface about the prior: keep points within the radius of the
    # point moved to the closest seen depth there (the chain's wrist depth may be off).
    p = p[np.linalg.norm(p - c, axis=1) < 1.5 * radius_mm]
    if len(p) < 5:
        return None
    px_area = (step / intrinsics.fx) * (step / intrinsics.fy)
    front = percentile(p[:, 2], 5)
    p = p[p[:, 2] < front + 0.75 * config.hand_length_mm]
    if _area(p, px_area) < config.min_area_mm2:
        return None
    return _settle(p, config)


def warm_up_localiser() -> None:
    """Localise and crop once on a small synthetic frame (a forearm reaching in from the border),
    so that the compiled kernels are loaded before a first frame needs them."""
    intr = CameraIntrinsics(160, 120, 143.6, 143.6, 79.5, 59.5)
    depth = np.zeros(intr.shape, np.float32)
    depth[40:75, :110] = np.linspace(420.0, 380.0, 110, dtype=np.float32)
    blobs = locate_hands(depth, intr, LocaliserConfig(target_width_px=80))
    crop_hand(depth, intr, blobs[0].centre if blobs else np.array([0.0, 0.0, 400.0]))
