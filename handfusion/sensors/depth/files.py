"""Depth frames from files (16-bit PNGs, recordings) and skeleton overlays, for ``estimate-depth``.

PNGs are read and written with Pillow.  Overlay colours follow DESIGN Fig. 2: the depth pose in
orange, turning red where a joint's confidence is below 0.3.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ... import conventions as cv
from ...camera import SR305, CameraIntrinsics, intrinsics_from_metadata
from ...errors import DepthFileError

#: The SR305 of the reference frames at 640x480 (0.125 mm per count).
SR305_INTRINSICS = SR305.intrinsics


def read_depth_png(path) -> np.ndarray:
    """``(H, W)`` uint16 counts of a 16-bit greyscale PNG; raises :class:`DepthFileError`."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with Image.open(path) as im:
            mode = im.mode
            if mode not in ("I;16", "I;16B", "I;16L", "I"):
                raise DepthFileError(f"{path}: not a 16-bit depth PNG (image mode {mode})")
            a = np.array(im)
    except FileNotFoundError:
        raise DepthFileError(f"{path}: no such file") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        if isinstance(exc, DepthFileError):
            raise
        raise DepthFileError(f"{path}: not a readable PNG ({type(exc).__name__})") from None
    if a.ndim != 2:
        raise DepthFileError(f"{path}: not a single-channel depth image (shape {a.shape})")
    if a.dtype != np.uint16:
        if a.min() < 0 or a.max() > 65535:
            raise DepthFileError(f"{path}: depth values outside 16 bits")
        a = a.astype(np.uint16)
    return a


@dataclass(frozen=True)
class DepthInput:
    """Frames to estimate: ``frames (N, H, W)`` counts, their names, the intrinsics and mm per count,
    and the hand in view (a recording's metadata says; PNGs are taken for a right hand)."""

    frames: np.ndarray
    names: list[str]
    intrinsics: CameraIntrinsics
    depth_unit_mm: float
    note: str = ""
    side: str = "right"


def load_inputs(paths, intrinsics=None, depth_unit_mm: float | None = None) -> DepthInput:
    """Read a recording (``.mcap``) or 16-bit depth PNGs (not both).  ``intrinsics``: ``(fx, fy,
    cx, cy)`` for PNGs (default SR305; scaled to the image size if it is not 640x480)."""
    from ...errors import RecordingError
    from ...io.recording.reader import read_recording

    paths = [Path(p) for p in paths]
    mcaps = [p for p in paths if p.suffix.lower() == ".mcap"]
    if mcaps:
        if len(paths) != 1:
            raise DepthFileError(f"{mcaps[0]}: give one recording alone (not with other inputs)")
        try:
            rec = read_recording(mcaps[0])
            frames = np.asarray(rec["depth"]["depth"])
            intr = intrinsics_from_metadata(rec.metadata)
        except RecordingError as exc:
            raise DepthFileError(str(exc)) from None
        except (KeyError, ValueError, TypeError) as exc:
            raise DepthFileError(f"{mcaps[0]}: no usable depth stream ({exc})") from None
        unit = intr.depth_unit_mm if depth_unit_mm is None else float(depth_unit_mm)
        if intrinsics is not None:
            fx, fy, cx, cy = intrinsics
            intr = CameraIntrinsics(
                intr.width, intr.height, fx, fy, cx, cy, intr.depth_unit_mm, intr.min_depth_mm, intr.max_depth_mm
            )
        check_frames(frames, intr, unit, mcaps[0])
        names = [f"{mcaps[0].name}#{i:05d}" for i in range(len(frames))]
        side = (rec.metadata.get("hand") or {}).get("side", "right")
        return DepthInput(frames, names, intr, unit, side=side if side in ("right", "left") else "right")
    images = [read_depth_png(p) for p in paths]
    shapes = {a.shape for a in images}
    if len(shapes) > 1:
        raise DepthFileError(
            f"{paths[[a.shape for a in images].index(images[-1].shape)]}: the PNGs differ in size {sorted(shapes)}"
        )
    h, w = images[0].shape
    unit = 0.125 if depth_unit_mm is None else float(depth_unit_mm)
    note = ""
    if intrinsics is None:
        base = SR305_INTRINSICS
        if (w, h) != (base.width, base.height):
            base = base.scaled(w, h)
            note = f"no --intrinsics: SR305 intrinsics scaled to {w}x{h}"
        fx, fy, cx, cy = base.fx, base.fy, base.cx, base.cy
    else:
        fx, fy, cx, cy = intrinsics
    frames = np.stack(images)
    check_depth_unit(frames, unit, paths[0])
    try:
        intr = CameraIntrinsics(w, h, fx, fy, cx, cy, depth_unit_mm=unit, max_depth_mm=min(1500.0, 65535 * unit))
    except ValueError as exc:
        raise DepthFileError(f"{paths[0]}: bad camera for these frames ({exc})") from None
    check_frames(frames, intr, unit, paths[0])
    return DepthInput(frames, [str(p) for p in paths], intr, unit, note)


#: The median valid depth of a set of frames must lie in this range (mm) for its depth unit to be believed.
PLAUSIBLE_DEPTH_MM = (100.0, 20000.0)


def check_frames(frames, intrinsics: CameraIntrinsics, depth_unit_mm: float, where) -> None:
    """Raise :class:`DepthFileError` naming ``where`` when the camera does not fit the frames
    (principal point outside the image, an implausible field of view) or the depth unit is
    implausible (:func:`check_depth_unit`)."""
    from .plausibility import camera_problem

    problem = camera_problem(intrinsics)
    if problem:
        raise DepthFileError(f"{where}: {problem}")
    check_depth_unit(frames, depth_unit_mm, where)


def check_depth_unit(frames, depth_unit_mm: float, where) -> None:
    """Raise :class:`DepthFileError` naming ``where`` when ``depth_unit_mm`` puts the median valid
    depth of ``frames (N, H, W)`` outside :data:`PLAUSIBLE_DEPTH_MM` (a unit off by 1000x).  Frames
    without any valid depth pass: each then gives no hand, with its reason."""
    a = np.asarray(frames)
    sample = a[:, ::4, ::4] if a.ndim == 3 else a
    if sample.dtype.kind == "u":
        valid = (sample > 0) & (sample < np.iinfo(sample.dtype).max)
    else:
        valid = np.isfinite(sample) & (sample > 0)
    if not valid.any():
        return
    median_mm = float(np.median(sample[valid])) * float(depth_unit_mm)
    lo, hi = PLAUSIBLE_DEPTH_MM
    if not (lo <= median_mm <= hi):
        raise DepthFileError(
            f"{where}: at {depth_unit_mm:g} mm per count the median depth is {median_mm / 1000.0:.3g} m "
            f"(expected {lo / 1000.0:g}-{hi / 1000.0:g} m): wrong --depth-unit?"
        )


# --------------------------------------------------------------------------- overlays

#: ``(20, 2)`` H_D bones (parent, child).
BONES = np.array([(0, c[0]) for c in cv.FINGER_CHAINS] + [(c[k], c[k + 1]) for c in cv.FINGER_CHAINS for k in range(3)])
_ORANGE, _RED = np.array([255, 150, 0]), np.array([230, 20, 20])


def _colour(conf: float) -> tuple[int, int, int]:
    t = float(np.clip(conf / 0.3, 0.0, 1.0))  # 1: orange at and above 0.3; towards red below
    return tuple(int(v) for v in _RED + t * (_ORANGE - _RED))


def overlay_image(depth_mm: np.ndarray, intrinsics: CameraIntrinsics, joints, confidence, hand_found: bool):
    """An RGB ``PIL.Image`` of the depth (near = bright) with the skeleton drawn on it."""
    from PIL import Image, ImageDraw

    d = np.asarray(depth_mm, float)
    good = d > 0
    if good.any():
        lo, hi = np.percentile(d[good], [1, 99])
        lo, hi = (lo, hi) if hi > lo else (lo, lo + 1.0)
        grey = np.where(good, 255.0 - 200.0 * np.clip((d - lo) / (hi - lo), 0, 1), 0).astype(np.uint8)
    else:
        grey = np.zeros(d.shape, np.uint8)
    im = Image.fromarray(np.stack([grey] * 3, -1))
    draw = ImageDraw.Draw(im)
    if hand_found:
        uv = intrinsics.project(np.asarray(joints, float))
        width = max(1, intrinsics.width // 320)
        for a, b in BONES:
            if np.all(np.isfinite(uv[[a, b]])):
                draw.line([tuple(uv[a]), tuple(uv[b])], fill=_colour(min(confidence[a], confidence[b])), width=width)
        r = 2 * width
        for k, (u, v) in enumerate(uv):
            if np.isfinite(u) and np.isfinite(v):
                draw.ellipse([u - r, v - r, u + r, v + r], fill=_colour(confidence[k]))
    else:
        draw.text((4, 4), "no hand", fill=(255, 60, 60))
    return im
