"""Calibrating the depth estimator's confidence: a logistic fit on simulated frames of calibration
users, plus hand-free clutter frames (:func:`calibrate_confidence`).  Run by ``train-depth`` and
``calibrate-depth``; tracking reads the fitted numbers from the weights file and needs only :mod:`.estimator`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ... import conventions as cv
from ...camera import CameraIntrinsics
from ...sim.depth import Occluder, capture, render
from .confidence import CORRECT_MM, _sigmoid
from .estimator import DepthPoseEstimator
from .synth.config import SceneConfig
from .synth.frames import _noise, frame_rng, synth_frame
from .synth.scene import _MODELS


def _fit_logistic(x: np.ndarray, y: np.ndarray, l2: float = 1.0, iterations: int = 50, weights=None):
    """L2-regularised logistic regression by Newton's method, ``weights (N,)`` per sample (default
    1): ``(coef (D,), bias)``."""
    n, d = x.shape
    w = np.ones(n) if weights is None else np.asarray(weights, float)
    a = np.concatenate([x, np.ones((n, 1))], axis=1)
    beta = np.zeros(d + 1)
    reg = np.full(d + 1, l2)
    reg[-1] = 0.0
    for _ in range(iterations):
        p = _sigmoid(a @ beta)
        g = a.T @ (w * (p - y)) + reg * beta
        h = (a * (w * p * (1 - p))[:, None]).T @ a + np.diag(reg) + 1e-9 * np.eye(d + 1)
        step = np.linalg.solve(h, g)
        beta -= step
        if np.abs(step).max() < 1e-7:
            break
    return beta[:-1], float(beta[-1])


def _negative_frame(rng: np.random.Generator):
    """A frame with clutter but no hand (spheres, boxes, capsules, maybe a wall)."""
    intr = CameraIntrinsics.sr300_like()
    occ = []
    for _ in range(int(rng.integers(1, 4))):
        z = rng.uniform(300, 800)
        c = np.array([rng.uniform(-0.4, 0.4) * z, rng.uniform(-0.3, 0.3) * z, z])
        kind = rng.integers(3)
        if kind == 0:
            occ.append(Occluder.sphere(c, rng.uniform(20, 80)))
        elif kind == 1:
            occ.append(Occluder.box(c, rng.uniform(20, 120, 3)))
        else:
            d = rng.normal(0, 1, 3) * [1, 1, 0.3]
            occ.append(Occluder.capsule(c, c + 150 * d / np.linalg.norm(d), rng.uniform(10, 40)))
    if rng.random() < 0.5:
        occ.append(Occluder.plane([0, 0, rng.uniform(700, 1000)], [0, 0, -1.0]))
    model = _MODELS.get(0)
    far = np.zeros((len(model.centre_names), 3))
    far[:, 2] = -500.0  # the hand behind the camera: not seen
    result = render(far, model, intr, occ)
    return capture(result.depth_mm, intr, rng, _noise(rng)), intr


def calibrate_confidence(
    estimator: DepthPoseEstimator,
    n_frames: int = 400,
    seed: int = 777,
    progress: bool = False,
    negative_share: float = 0.15,
    negative_weight: float = 0.3,
    cameras: str = "sr305",
):
    """Fit the confidence on simulated frames of calibration users (training-like scenes of
    ``cameras``, ``SceneConfig.cameras``, plus
    hand-free clutter frames whose joints all count as wrong, weighing ``negative_weight`` each in
    the fit).  Returns ``(calibration dict, report)``."""
    saved = estimator.calibration, estimator.found_threshold
    estimator.calibration, estimator.found_threshold = None, 0.0
    scene = SceneConfig.calibration()
    if cameras != "sr305":
        scene = replace(scene, cameras=cameras)
    feats, labels, frame_ids = [], [], []
    items = range(n_frames)
    if progress:
        from tqdm import tqdm

        items = tqdm(items, desc="calibrating confidence", unit="frame", leave=False)
    try:
        for i in items:
            rng = frame_rng(seed, i)
            if rng.random() < negative_share:
                depth, intr = _negative_frame(rng)
                truth = None
            else:
                fr = synth_frame(rng, scene)
                depth, intr, truth = fr.depth, fr.intrinsics, fr.joints
            pose, f = estimator.estimate(depth, intr, _features=True)
            if f is None:
                continue
            err = np.full(cv.N_HD_JOINTS, np.inf) if truth is None else np.linalg.norm(pose.joints - truth, axis=1)
            feats.append(f)
            labels.append(err < CORRECT_MM)
            frame_ids.append(np.full(cv.N_HD_JOINTS, truth is None))
    finally:
        estimator.calibration, estimator.found_threshold = saved
    x = np.concatenate(feats)
    y = np.concatenate(labels).astype(float)
    neg = np.concatenate(frame_ids)
    mean, std = x.mean(0), x.std(0)
    std[std < 1e-6] = 1.0
    mean[-cv.N_HD_JOINTS :], std[-cv.N_HD_JOINTS :] = 0.0, 1.0  # joint indicators as they are
    # Hand-free frames weigh less in the fit: at full weight the logistic spent itself telling
    # clutter from a hand, and ranked the joints within a hand worse (Spearman rho -0.52 against
    # -0.57 at 0.3, on held-out frames); at 0.3 the threshold below still rejects every hand-free frame.
    coef, bias = _fit_logistic((x - mean) / std, y, weights=np.where(neg, negative_weight, 1.0))
    conf = _sigmoid(((x - mean) / std) @ coef + bias)
    # hand_found: the mean confidence a frame needs.  Good frames: hands with at least half the
    # joints right; bad frames: hand-free clutter and hands with under a tenth right (a wrong blob).
    # The threshold rejects the most bad frames while rejecting at most 5 % of the good ones.
    per_frame = conf.reshape(-1, cv.N_HD_JOINTS).mean(1)
    is_neg = neg.reshape(-1, cv.N_HD_JOINTS)[:, 0]
    right = y.reshape(-1, cv.N_HD_JOINTS).mean(1)
    good = ~is_neg & (right >= 0.5)
    bad = is_neg | (right < 0.1)
    threshold = 0.0
    if good.any() and bad.any():
        g = np.sort(per_frame[good])
        cands = g[: int(0.05 * len(g)) + 1]
        gain = [(per_frame[bad] < t).mean() - (g < t).mean() for t in cands]
        threshold = float(cands[int(np.argmax(gain))])
    neg_rejected = float((per_frame[is_neg] < threshold).mean()) if is_neg.any() else float("nan")
    bad_rejected = float((per_frame[bad] < threshold).mean()) if bad.any() else float("nan")
    good_rejected = float((per_frame[good] < threshold).mean()) if good.any() else float("nan")
    calibration = {
        "mean": mean.tolist(),
        "std": std.tolist(),
        "coef": coef.tolist(),
        "bias": bias,
        "found_threshold": threshold,
        "median_confidence": float(np.median(per_frame[~is_neg])) if (~is_neg).any() else 0.0,
        "frames": int(len(per_frame)),
        "correct_mm": CORRECT_MM,
    }
    report = (
        f"{len(per_frame)} frames ({int(is_neg.sum())} without a hand), {y[~neg].mean():.2f} of hand joints "
        f"within {CORRECT_MM:g} mm; hand_found threshold {threshold:.3f} rejects {neg_rejected:.2f} of hand-free frames, "
        f"{bad_rejected:.2f} of all bad frames and {good_rejected:.2f} of good ones"
    )
    return calibration, report
