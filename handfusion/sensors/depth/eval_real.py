"""``evaluate-real``: the depth estimator and its model fit on real frames without labels.

Label-free measures, per frame where a hand is found:

* **E3D** (mm) and **E2D** (px) of the sphere-mesh fit (:mod:`.model_fit`), for the fitted pose
  and for its start (the network's joints);
* **joints on the observed surface**: the share of joints whose sphere's image disc (radius
  ``fx r_joint / z_joint`` px, at least 2.5 px) holds valid depth of which at least
  :data:`SURFACE_SUPPORT_SHARE` lies within :data:`SURFACE_TOLERANCE_MM` of the sphere's front:
  ``|z_joint - r_joint - z_observed| <= 30 mm`` (a joint lies inside the finger, one radius behind
  the surface the camera sees; ``r_joint`` is the radius of the joint's sphere in the fitted or
  the template hand).  A share, not the disc's median: a fingertip's disc reaches past the finger's
  end and a far finger is narrower than the disc, so the median of a true joint's disc is often the
  background (on simulated frames the median failed 12 % of the visible true joints, 34 % of
  those under 2 px; the share fails 6 %: structured light 14 %, where the sensor erodes the
  edges, time of flight 5 %, active stereo 1 %; ``benchmarks/surface_check_ceiling.py``);
* **bone-length plausibility**: each phalange of the network's joints against the calibrated
  hand or the template (:func:`~handfusion.hand.model.default_hand`), and the share within ±20 %;
* the crop's source (``DepthPose.crop_source``: the previous pose, an external prior, the likeliest blob or a later one).

With ``annotations.txt`` beside SR305-style sequence folders (``directory gesture left right
subject`` per line), each sequence's gesture is checked on the fitted DOFs: gesture 1 (open palm,
fingers stretched and apart) needs every digit extended; gesture 2 (number two) the index and
middle extended and the others flexed; other sequences are reported without a check.  A digit is
extended when its summed flexion is below :data:`FINGER_EXTENDED_RAD` (fingers: MCP + PIP + DIP;
the simulator's gesture library puts a straight finger at 0.13 rad, a relaxed one at 0.83, a half-
flexed one at 1.93) or :data:`THUMB_EXTENDED_RAD` (thumb: MCP + IP towards the palm; "out" -0.1,
relaxed 0.3, across the palm 1.4).  A sequence agrees when most of its found frames do.  The hand
side comes from ``--hand``, else from the annotation, else right; both-hands sequences are
estimated as right hands and said to be so.
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ... import conventions as cv
from ...errors import InputError

SURFACE_TOLERANCE_MM = 30.0
#: ... for at least this share of the valid depth in its image disc (module docstring).
SURFACE_SUPPORT_SHARE = 0.25
BONE_TOLERANCE = 0.2
FINGER_EXTENDED_RAD = 1.0
THUMB_EXTENDED_RAD = 0.7
GESTURES = {0: "non-gesture", 1: "open palm", 2: "number two"}


@dataclass(frozen=True)
class Annotation:
    """One line of an SR305 ``annotations.txt``."""

    gesture: int
    left: bool
    right: bool
    subject: int

    @property
    def side(self) -> str:
        return "left" if self.left and not self.right else "right"


def read_annotations(path) -> dict[str, Annotation]:
    """``{directory: Annotation}``; a malformed line raises ``ValueError`` naming file and line."""
    out = {}
    path = Path(path)
    for k, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            if len(parts) != 5:
                raise ValueError
            g, left, right, subject = (int(v) for v in parts[1:])
        except ValueError:
            raise ValueError(f"{path}:{k}: expected 'directory gesture left right subject', got {line.strip()!r}") from None
        out[parts[0]] = Annotation(g, bool(left), bool(right), subject)
    return out


def digits_extended(dofs) -> np.ndarray:
    """``(..., 5)`` bool, thumb to pinky: whether each digit is extended (module docstring)."""
    d = np.asarray(dofs, float)
    f = cv.FLEXION
    fingers = d[..., f[1:, 0]] + d[..., f[1:, 1]] + d[..., f[1:, 2]] < FINGER_EXTENDED_RAD
    thumb = -(d[..., f[0, 1]] + d[..., f[0, 2]]) < THUMB_EXTENDED_RAD
    return np.concatenate([thumb[..., None], fingers], axis=-1)


def gesture_agrees(gesture: int, extended) -> bool | None:
    """Whether digits ``extended (5,)`` show ``gesture`` (None: no check for it)."""
    e = np.asarray(extended, bool)
    if gesture == 1:
        return bool(e.all())
    if gesture == 2:
        return bool(e[1] and e[2] and not e[0] and not e[3] and not e[4])
    return None


def disc_depths(depth_mm, intrinsics, joints, radii, box_px: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The observed depth about each joint: ``(in_view (N,) bool, depth (N, K) mm)``, the depth of
    the pixels inside the joint sphere's image disc (radius at least 2.5 px; with ``box_px``, also
    the ``(2 box_px + 1)^2`` window about its pixel), NaN elsewhere and where there is none.
    ``depth_mm (H, W)``, ``joints (N, 3)`` mm, ``radii (N,)`` mm."""
    d = np.asarray(depth_mm, np.float64)
    j = np.asarray(joints, float)
    h, w = d.shape
    uv = intrinsics.project(j)
    with np.errstate(invalid="ignore", divide="ignore"):
        r_px = np.maximum(np.nan_to_num(intrinsics.fx * np.asarray(radii, float) / j[:, 2]), 2.0)
        in_view = (
            np.isfinite(uv).all(axis=1) & (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < h - 0.5)
        )
    big = int(min(np.ceil(r_px.max()), 60))
    step = np.arange(-big, big + 1)
    u = np.where(in_view, np.floor(np.nan_to_num(uv[:, 0]) + 0.5), 0).astype(np.intp)
    v = np.where(in_view, np.floor(np.nan_to_num(uv[:, 1]) + 0.5), 0).astype(np.intp)
    rows, cols = v[:, None] + step, u[:, None] + step
    win = d[np.clip(rows, 0, h - 1)[:, :, None], np.clip(cols, 0, w - 1)[:, None, :]]
    inside = ((rows >= 0) & (rows < h))[:, :, None] & ((cols >= 0) & (cols < w))[:, None, :]
    disc = (step[None, :, None] ** 2 + step[None, None, :] ** 2) <= np.maximum(r_px, 2.5)[:, None, None] ** 2
    if box_px:
        disc |= (np.abs(step)[None, :, None] <= box_px) & (np.abs(step)[None, None, :] <= box_px)
    return in_view, np.where(inside & disc & (win > 0), win, np.nan).reshape(len(j), -1)


def joints_on_surface(depth_mm, intrinsics, joints, radii) -> np.ndarray:
    """``(21,)`` bool: of the valid depth inside the joint sphere's image disc (radius at least
    2.5 px), at least :data:`SURFACE_SUPPORT_SHARE` within 30 mm of the sphere's front (module
    docstring).  ``depth_mm (H, W)``, ``joints (21, 3)`` mm, ``radii (21,)`` mm."""
    in_view, depth = disc_depths(depth_mm, intrinsics, joints, radii)
    front = (np.asarray(joints, float)[:, 2] - np.asarray(radii, float))[:, None]
    with np.errstate(invalid="ignore"):
        near = np.abs(depth - front) <= SURFACE_TOLERANCE_MM  # False where there is no depth (NaN)
    support = near.sum(axis=1)
    return in_view & (support > 0) & (support >= SURFACE_SUPPORT_SHARE * np.isfinite(depth).sum(axis=1))


@dataclass
class FrameResult:
    name: str
    sequence: str
    found: bool
    reason: str = ""
    source: str = ""
    e3d_mm: float = float("nan")
    e2d_px: float = float("nan")
    e3d_start_mm: float = float("nan")
    e2d_start_px: float = float("nan")
    on_surface: float = float("nan")
    on_surface_network: float = float("nan")
    bone_ratio: list = field(default_factory=list)
    extended: list = field(default_factory=list)
    ms: float = float("nan")


#: Measurements a phalange needs before the calibrated hand takes its length (the median).
MIN_SHAPE_MEASUREMENTS = 3


def calibrate_hands(estimator, inputs, order, hands, groups, tracking: bool = True) -> dict:
    """``{group: HandModel}`` (right hands): each group's (sequence's) hand shape
    from the network's confident joints of its frames (:class:`~handfusion.calibration.hand_shape.HandShapeEstimator`,
    left hands mirrored), the template scaled to it where a phalange has too few measurements."""
    from ...calibration.hand_shape import HandShapeEstimator
    from ...hand.model import REFERENCE_BREADTH_MM, REFERENCE_LENGTH_MM, default_hand

    flip = np.array([-1.0, 1.0, 1.0])
    joints: dict = {}
    previous, last = None, None
    for i in order:
        seq = Path(inputs.names[i]).parent
        if seq != last:
            previous, last = None, seq
        pose = estimator.estimate(
            inputs.frames[i],
            inputs.intrinsics,
            inputs.depth_unit_mm,
            previous if tracking else None,
            side=hands[i],
            fit_model=False,
        )
        previous = pose
        if pose.hand_found:
            j = pose.joints * flip if hands[i] == "left" else pose.joints
            joints.setdefault(groups[i], []).append((j, pose.confidence))
    models = {}
    template = default_hand()
    for key, items in joints.items():
        shape = HandShapeEstimator(template).update(np.array([j for j, _ in items]), np.array([c for _, c in items]))
        known = shape.measurements >= MIN_SHAPE_MEASUREMENTS
        if not known.any():
            continue
        scale = float(np.clip(np.median(shape.phalange_lengths[known] / template.phalange_lengths[known]), 0.8, 1.25))
        scaled = default_hand("right", REFERENCE_LENGTH_MM * scale, REFERENCE_BREADTH_MM * scale)
        models[key] = scaled.with_shape(np.where(known, shape.phalange_lengths, scaled.phalange_lengths))
    return models


def evaluate_frames(estimator, inputs, side: str | None = None, overlay_dir=None, tracking: bool = True, calibrate: bool = True):
    """Estimate (with the model fit) every frame of ``inputs`` (:class:`~.files.DepthInput`),
    sequence by sequence (tracking within one).  With ``calibrate`` the fitted hand is each
    sequence's calibrated shape (:func:`calibrate_hands`, a first pass of the network over its
    frames), else the template scaled per frame.  Returns
    ``(frames [FrameResult], sequences {name: {...}}, hands {group: HandModel})``."""
    from ...hand.model import default_hand
    from ...hand.reconstruction import phalange_lengths_from_joints
    from .files import overlay_image

    names = [Path(n) for n in inputs.names]
    order = sorted(range(len(names)), key=lambda i: (str(names[i].parent), _frame_key(names[i])))
    notes_cache: dict = {}
    anns = {i: _annotation(names[i], notes_cache) for i in order}
    hands = {i: side or (anns[i].side if anns[i] else inputs.side) for i in order}
    # One shape per sequence, as the tracker calibrates one per session (pooling a subject's
    # sequences measured worse here: the network's bone lengths shift with the pose).
    groups = {i: names[i].parent.name or "." for i in order}
    models = calibrate_hands(estimator, inputs, order, hands, groups, tracking) if calibrate else {}
    results: list[FrameResult] = []
    sequences: dict = {}
    previous, last_seq = None, None
    for i in order:
        path = names[i]
        seq = path.parent.name or "."
        ann = anns[i]
        hand = hands[i]
        if seq not in sequences:
            sequences[seq] = {
                "side": hand,
                "gesture": ann.gesture if ann else None,
                "hand_shape": groups[i] if groups[i] in models else "template",
                "both_hands": bool(ann and ann.left and ann.right),
                "frames": [],
            }
        if seq != last_seq:
            previous, last_seq = None, seq
        depth_mm = inputs.frames[i].astype(np.float32) * np.float32(inputs.depth_unit_mm)
        pose = estimator.estimate(
            inputs.frames[i],
            inputs.intrinsics,
            inputs.depth_unit_mm,
            previous if tracking else None,
            side=hand,
            fit_model=True,
            hand_model=models.get(groups[i]),
        )
        previous = pose
        r = FrameResult(
            str(path), seq, bool(pose.hand_found), pose.reason, pose.crop_source, ms=pose.timings.get("total", np.nan)
        )
        fit = pose.fit
        if pose.hand_found:
            template = default_hand(hand)
            net = fit.start_joints if fit is not None else pose.joints
            r.bone_ratio = (phalange_lengths_from_joints(net) / template.phalange_lengths).ravel().tolist()
            radii = template.radii[template.hd_centre_index]
            r.on_surface_network = float(joints_on_surface(depth_mm, inputs.intrinsics, net, radii).mean())
            if fit is not None:
                radii = fit.model.radii[fit.model.hd_centre_index]
                r.e3d_mm, r.e2d_px, r.e3d_start_mm, r.e2d_start_px = fit.e3d_mm, fit.e2d_px, fit.e3d_start_mm, fit.e2d_start_px
                r.extended = digits_extended(fit.dofs).tolist()
            else:
                from ...hand.angles import angles_from_joints

                r.extended = digits_extended(angles_from_joints(pose.joints, "fixed", template)).tolist()
            r.on_surface = float(joints_on_surface(depth_mm, inputs.intrinsics, pose.joints, radii).mean())
        results.append(r)
        sequences[seq]["frames"].append(len(results) - 1)
        if overlay_dir is not None:
            im = overlay_image(depth_mm, inputs.intrinsics, pose.joints, pose.confidence, bool(pose.hand_found))
            if fit is not None:
                im = draw_model(im, fit, inputs.intrinsics)
            im.save(Path(overlay_dir) / f"{seq}_{path.stem}.png")
    for info in sequences.values():
        frames = [results[k] for k in info.pop("frames")]
        found = [f for f in frames if f.found and f.extended]
        checks = [gesture_agrees(info["gesture"], f.extended) for f in found] if info["gesture"] is not None else []
        checks = [c for c in checks if c is not None]
        info.update(
            {
                "frames": len(frames),
                "found": sum(f.found for f in frames),
                "gesture_name": GESTURES.get(info["gesture"], str(info["gesture"])) if info["gesture"] is not None else None,
                "frames_agreeing": sum(checks) if checks else None,
                "agrees": (sum(checks) > 0.5 * len(checks)) if checks else None,
                "extended_share": np.mean([f.extended for f in found], axis=0).round(2).tolist() if found else None,
            }
        )
    return results, sequences, models


def _frame_key(path: Path):
    return (0, int(path.stem), "") if path.stem.isdigit() else (1, 0, path.stem)


def _annotation(path: Path, cache: dict):
    notes = path.parent.parent / "annotations.txt"
    if notes not in cache:
        cache[notes] = read_annotations(notes) if notes.is_file() else {}
    return cache[notes].get(path.parent.name)


def draw_model(im, fit, intrinsics):
    """``im`` (RGB PIL image) with the fitted model's silhouette shaded over it in cyan."""
    from PIL import Image, ImageDraw

    from .model_fit import model_silhouette

    mask = Image.new("L", im.size, 0)
    draw = ImageDraw.Draw(mask)
    for u, v, r in model_silhouette(fit.centres, fit.model, intrinsics):
        if np.isfinite(u) and np.isfinite(v) and np.isfinite(r):
            draw.ellipse([u - r, v - r, u + r, v + r], fill=110)
    tint = Image.new("RGB", im.size, (0, 200, 255))
    out = Image.composite(tint, im, mask)
    edge = np.asarray(mask) > 0
    ring = edge & ~(np.roll(edge, 1, 0) & np.roll(edge, -1, 0) & np.roll(edge, 1, 1) & np.roll(edge, -1, 1))
    a = np.asarray(out).copy()
    a[ring] = (0, 230, 255)
    # The skeleton stays on top: redraw its pixels from the original where it was drawn.
    orig = np.asarray(im)
    skeleton = (orig[..., 0].astype(int) - orig[..., 2]) > 60
    a[skeleton] = orig[skeleton]
    return Image.fromarray(a)


def summary(results, sequences, hands=None) -> dict:
    """The figures ``evaluate-real`` prints, as a JSON-ready dict."""
    from ...hand.model import default_hand

    found = [r for r in results if r.found]
    fitted = [r for r in found if np.isfinite(r.e3d_mm)]

    def stats(values):
        v = np.asarray(values, float)
        v = v[np.isfinite(v)]
        return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90))} if len(v) else {"median": None, "p90": None}

    ratios = np.array([r.bone_ratio for r in found]) if found else np.zeros((0, 15))
    checked = [s for s in sequences.values() if s["agrees"] is not None]
    return {
        "frames": len(results),
        "found": len(found),
        "reasons": dict(Counter(r.reason for r in results if not r.found)),
        "e3d_mm": stats([r.e3d_mm for r in fitted]),
        "e2d_px": stats([r.e2d_px for r in fitted]),
        "e3d_network_mm": stats([r.e3d_start_mm for r in fitted]),
        "e2d_network_px": stats([r.e2d_start_px for r in fitted]),
        "on_surface": float(np.mean([r.on_surface for r in found])) if found else None,
        "on_surface_network": float(np.mean([r.on_surface_network for r in found])) if found else None,
        "bone_ratio_median": np.median(ratios, axis=0).reshape(5, 3).round(3).tolist() if len(ratios) else None,
        "bones_within_20pct": float(np.mean(np.abs(ratios - 1.0) <= BONE_TOLERANCE)) if len(ratios) else None,
        "crop_source": dict(Counter(r.source for r in found)),
        "ms_mean": float(np.nanmean([r.ms for r in results])) if results else None,
        "sequences": sequences,
        "gesture_agreement": f"{sum(s['agrees'] for s in checked)}/{len(checked)}" if checked else None,
        "hands": {
            k: {
                "phalange_lengths_mm": m.phalange_lengths.round(1).tolist(),
                "ratio_to_template": float(np.median(m.phalange_lengths / default_hand().phalange_lengths)),
            }
            for k, m in (hands or {}).items()
        },
    }


def format_summary(s: dict) -> str:
    def f(x, unit=""):
        return "n/a" if x is None else f"{x:.2f}{unit}"

    lines = [
        f"{s['frames']} frames: hand found in {s['found']} ({s['found'] / max(s['frames'], 1):.0%})"
        + (f"; not found: {', '.join(f'{k} ({v})' for k, v in s['reasons'].items())}" if s["reasons"] else ""),
        f"E3D (mm)   fitted median {f(s['e3d_mm']['median'])}, p90 {f(s['e3d_mm']['p90'])}   "
        f"(network's joints: median {f(s['e3d_network_mm']['median'])}, p90 {f(s['e3d_network_mm']['p90'])})",
        f"E2D (px)   fitted median {f(s['e2d_px']['median'])}, p90 {f(s['e2d_px']['p90'])}   "
        f"(network's joints: median {f(s['e2d_network_px']['median'])}, p90 {f(s['e2d_network_px']['p90'])})",
        f"joints on the observed surface (|z - r - observed| <= {SURFACE_TOLERANCE_MM:g} mm for {SURFACE_SUPPORT_SHARE:.0%} of their disc): "
        f"{f(s['on_surface'] and 100 * s['on_surface'], ' %')} reported ({f(s['on_surface_network'] and 100 * s['on_surface_network'], ' %')} network)",
        f"bones within +-{BONE_TOLERANCE:.0%} of the hand model: {f(s['bones_within_20pct'] and 100 * s['bones_within_20pct'], ' %')}; "
        f"median ratio per digit (thumb..pinky, base to tip): "
        + (
            "n/a"
            if s["bone_ratio_median"] is None
            else "  ".join("/".join(f"{v:.2f}" for v in d) for d in s["bone_ratio_median"])
        ),
        f"crop source: {', '.join(f'{k} {v}' for k, v in s['crop_source'].items()) or 'n/a'}; mean {f(s['ms_mean'])} ms per frame",
        "fitted hand: "
        + (
            "; ".join(
                f"{k} calibrated from the network's confident joints ({v['ratio_to_template']:.2f}x the template's phalanges)"
                for k, v in s["hands"].items()
            )
            or "the template scaled per frame"
        ),
    ]
    if any(v["gesture"] is not None for v in s["sequences"].values()):
        lines.append(f"gestures (annotations.txt): agreement {s['gesture_agreement'] or 'n/a (no checked sequence)'}")
    for name, v in s["sequences"].items():
        g = v["gesture_name"] or "no annotation"
        check = (
            ""
            if v["agrees"] is None
            else f"; {'agrees' if v['agrees'] else 'DISAGREES'} ({v['frames_agreeing']}/{v['found']} frames)"
        )
        hands = " (both hands in view: estimated as a right hand)" if v["both_hands"] else ""
        ext = "" if v["extended_share"] is None else f"; extended share thumb..pinky {v['extended_share']}"
        lines.append(f"  {name}: {g}, {v['side']} hand{hands}, found {v['found']}/{v['frames']}{check}{ext}")
    return "\n".join(lines)


def run_eval_real_command(args) -> int:
    """``handfusion evaluate-real``: see :func:`~.cli.add_commands`."""
    from .cascade import load_estimator
    from .files import DepthFileError, load_inputs

    inputs = load_inputs(args.inputs, args.intrinsics, args.depth_unit)
    if any(Path(n).suffix.lower() == ".mcap" for n in inputs.names[:1]) or "#" in inputs.names[0]:
        raise DepthFileError(f"{args.inputs[0]}: evaluate-real reads depth PNGs (use evaluate for recordings)")
    for p in {Path(n).parent.parent / "annotations.txt" for n in inputs.names}:
        if p.is_file():
            read_annotations(p)
    if inputs.note:
        print(f"note: {inputs.note}", file=sys.stderr)
    est = load_estimator(args.weights)
    overlay = Path(args.overlay) if args.overlay else None
    try:
        if overlay is not None:
            overlay.mkdir(parents=True, exist_ok=True)
        results, sequences, hands = evaluate_frames(
            est, inputs, args.hand, overlay, tracking=not args.no_tracking, calibrate=not args.no_calibration
        )
        s = summary(results, sequences, hands)
        print(format_summary(s))
        if args.json:
            s["per_frame"] = [vars(r) for r in results]
            Path(args.json).write_text(json.dumps(s, indent=1, default=_json_default))
    except OSError as exc:
        raise InputError(f"{exc.filename}: cannot write ({exc.strerror})") from None
    return 0


def _json_default(x):
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x).__name__)
