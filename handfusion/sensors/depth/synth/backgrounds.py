"""Real backgrounds: depth frames whose hand-free part is composited behind the simulated hand.

:func:`background_files` finds the 16-bit depth PNGs of a folder, :func:`load_background` clears
the hand and arm out of one, and the frame builders put one behind the hand in
``SceneConfig.background_share`` of the frames.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from ....camera import CameraIntrinsics
from .config import SceneConfig


@lru_cache(maxsize=4)
def _backgrounds(paths: tuple[str, ...], unit_mm: float) -> tuple[np.ndarray, ...]:
    return tuple(load_background(p, unit_mm) for p in paths)


def background_files(folder) -> tuple[str, ...]:
    """The 16-bit depth PNGs under ``folder`` (recursively, sorted); ValueError naming it when there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: no such folder of background depth frames")
    files = tuple(str(p) for p in sorted(folder.rglob("*.png")))
    if not files:
        raise ValueError(f"{folder}: no .png depth frames in it")
    return files


def load_background(path, unit_mm: float = 0.125, clear_mm: float = 250.0) -> np.ndarray:
    """``(H, W)`` float32 mm of a real depth frame with its hand cleared: the nearest surface (the
    0.5th percentile of the valid depth) and everything within ``clear_mm`` behind it is taken
    for the hand and arm and set to 0, grown by 2 % of the width.  ValueError naming the file."""
    from PIL import Image, UnidentifiedImageError
    from scipy import ndimage

    try:
        with Image.open(path) as im:
            a = np.asarray(im)
    except (OSError, UnidentifiedImageError) as exc:
        raise ValueError(f"{path}: not a readable depth PNG ({exc})") from exc
    if a.ndim != 2 or a.dtype.kind not in "ui":
        raise ValueError(f"{path}: a background must be a single-channel 16-bit depth PNG, got {a.dtype} {a.shape}")
    z = a.astype(np.float32) * np.float32(unit_mm)
    valid = z > 0
    if valid.sum() < 100:
        raise ValueError(f"{path}: fewer than 100 valid depth pixels")
    nearest = float(np.percentile(z[valid], 0.5))
    hand = valid & (z < nearest + clear_mm)
    hand = ndimage.binary_dilation(hand, iterations=max(1, int(0.02 * z.shape[1])))
    z[hand] = 0.0
    return z


def _with_background(rng, config: SceneConfig, exact, intr: CameraIntrinsics, full: CameraIntrinsics, z_far: float):
    """``exact`` with a real background behind it (in ``background_share`` of the frames): one of
    the backgrounds, flipped at random, resampled (nearest) to the full image ``full`` of which
    ``intr`` is a window, moved so that its near side (2nd percentile) lies 100–800 mm behind the
    hand's far side (and 100 mm inside the camera's range where that allows)."""
    if rng.random() >= config.background_share:
        return exact
    frames = _backgrounds(config.backgrounds, float(config.background_unit_mm))
    bg = frames[int(rng.integers(len(frames)))]
    if rng.random() < 0.5:
        bg = bg[:, ::-1]
    u0, v0 = int(round(full.cx - intr.cx)), int(round(full.cy - intr.cy))
    rows = ((np.arange(intr.height) + v0 + 0.5) * bg.shape[0] / full.height).astype(np.intp)
    cols = ((np.arange(intr.width) + u0 + 0.5) * bg.shape[1] / full.width).astype(np.intp)
    patch = bg[np.clip(rows, 0, bg.shape[0] - 1)[:, None], np.clip(cols, 0, bg.shape[1] - 1)[None, :]]
    seen = bg[bg > 0]
    if not seen.size:
        return exact
    lo = z_far + 100.0
    target = rng.uniform(lo, max(lo, min(z_far + 800.0, full.max_depth_mm - 100.0)))  # inside the range where it can be
    patch = np.where(patch > 0, patch + np.float32(target - float(np.percentile(seen, 2.0))), 0.0)
    patch = np.where(patch > z_far, patch, 0.0).astype(np.float32)
    front = (exact > 0) & ((patch <= 0) | (exact < patch))
    return np.where(front, exact, patch).astype(np.float32)
