"""Pose refinement: a learnt correction of the voted joints, in the hand's own frame.

The votes' errors are not noise alone.  They grow along each finger (MCP about 5 mm, tips 14–21
on the held-out test), tips land 5–7 mm short along their bone (their votes pull inwards), and a
flexed finger seen end-on comes out straighter than it is.  These errors depend on the pose and
on the view, so a small MLP learns them: it sees the 21 voted joints in the palm frame they span
(where the hand sits and how it is turned in the camera does not matter), each joint's vote and
depth-agreement statistics (:func:`~.estimator.confidence_features`) and the direction the
camera looks at the palm from, and returns a correction of every joint in that frame.

``handfusion train-depth`` (and ``calibrate-depth`` for a trained network) fits it on simulated
frames of training users, after the network.  At run time it is three matrix products in numpy.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from ... import conventions as cv
from ...hand.angles import hand_frame_from_joints
from .crop import palm_centre_from_joints

#: Per-joint statistics the refiner reads: the columns of ``confidence_features`` before the joint indicators.
N_JOINT_FEATURES = 13
#: Input scale of the joints (mm) and output scale of the corrections (mm): the MLP works in units of order one.
JOINT_SCALE_MM = 100.0
CORRECTION_SCALE_MM = 10.0
#: A frame whose median joint error exceeds this (mm) found some other object: left out of the fit.
LOCALISED_MM = 40.0
#: Frames a refiner is fitted on by default: 11 min on 2 cores, so that ``train-depth`` ends within
#: 2 hours.  More frames help a little (on held-out calibration users 40,000 gave 8.9 mm, 80,000 8.4 mm
#: from the votes' 12.8); the shipped refiner was fitted on 100,000 (32 min).
DEFAULT_FRAMES = 40000


def palm_frame(joints) -> tuple[np.ndarray, np.ndarray]:
    """``(..., 3)`` mm palm centre and ``(..., 3, 3)`` rotation (columns: the hand's X, Y, Z in the
    camera frame) of H_D joints ``(..., 21, 3)`` mm."""
    rotation, _ = hand_frame_from_joints(joints)
    return palm_centre_from_joints(joints), rotation


def refiner_inputs(joints, features) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The MLP's input ``(..., 63 + 21 * 13 + 3)`` of joints ``(..., 21, 3)`` mm and per-joint
    statistics ``(..., 21, >= 13)``, and the palm frame ``(centre (..., 3), rotation (..., 3, 3))``."""
    joints = np.asarray(joints, float)
    centre, rotation = palm_frame(joints)
    local = np.einsum("...jk,...kl->...jl", joints - centre[..., None, :], rotation) / JOINT_SCALE_MM
    view = np.einsum("...k,...kl->...l", centre / np.linalg.norm(centre, axis=-1, keepdims=True), rotation)
    stats = np.asarray(features, float)[..., :N_JOINT_FEATURES]
    lead = joints.shape[:-2]
    x = np.concatenate([local.reshape(lead + (-1,)), stats.reshape(lead + (-1,)), view], axis=-1)
    return x, centre, rotation


@dataclass(frozen=True, eq=False)  # arrays inside: compare refiners by their outputs
class PoseRefiner:
    """A residual MLP on voted joints (see the module docstring).

    Attributes:
        mean, std: ``(D,)`` input standardisation.
        weights, biases: the layers' ``(D_in, D_out)`` matrices and ``(D_out,)`` offsets, float32;
            ReLU between layers, the last gives ``(63,)`` corrections in units of ``CORRECTION_SCALE_MM``.
        report: how it was fitted (frames, error before and after on the held-out part).
    """

    mean: np.ndarray
    std: np.ndarray
    weights: tuple
    biases: tuple
    report: str = ""

    def correction(self, joints, features) -> np.ndarray:
        """``(..., 21, 3)`` mm to add to ``joints (..., 21, 3)`` mm, in the camera frame."""
        x, _, rotation = refiner_inputs(joints, features)
        h = ((x - self.mean) / self.std).astype(np.float32)
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = h @ w + b
            if k < len(self.weights) - 1:
                h = np.maximum(h, 0.0)
        local = h.reshape(h.shape[:-1] + (cv.N_HD_JOINTS, 3)).astype(float) * CORRECTION_SCALE_MM
        return np.einsum("...kl,...jl->...jk", rotation, local)

    def apply(self, joints, features) -> np.ndarray:
        """Refined ``(..., 21, 3)`` mm; frames whose palm frame is undefined (coincident joints) keep their joints."""
        joints = np.asarray(joints, float)
        with np.errstate(invalid="ignore", divide="ignore"):
            refined = joints + self.correction(joints, features)
        ok = np.isfinite(refined).all(axis=(-2, -1), keepdims=True)
        return np.where(ok, refined, joints)

    # ------------------------------------------------------------------ storage

    def to_dict(self) -> dict:
        """Plain types and tensors (a weights file's ``refiner`` entry; loads with ``weights_only=True``)."""
        import torch

        return {
            "mean": torch.from_numpy(np.asarray(self.mean, np.float64)),
            "std": torch.from_numpy(np.asarray(self.std, np.float64)),
            "weights": [torch.from_numpy(np.asarray(w)) for w in self.weights],
            "biases": [torch.from_numpy(np.asarray(b)) for b in self.biases],
            "report": self.report,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "PoseRefiner":
        def arr(v, dtype):
            return np.ascontiguousarray(v.numpy() if hasattr(v, "numpy") else np.asarray(v), dtype)

        weights = tuple(arr(w, np.float32) for w in d["weights"])
        biases = tuple(arr(b, np.float32) for b in d["biases"])
        mean, std = arr(d["mean"], float), arr(d["std"], float)
        if not weights or len(weights) != len(biases) or weights[0].shape[0] != mean.shape[0] \
                or weights[-1].shape[1] != 3 * cv.N_HD_JOINTS:  # fmt: skip
            raise ValueError("refiner: layer shapes do not fit the joints")
        return cls(mean, std, weights, biases, str(d.get("report", "")))


# --------------------------------------------------------------------------- fitting


def fit_pose_refiner(joints, features, truth, hidden: int = 256, epochs: int = 40, batch: int = 256, lr: float = 2e-3,
                     dropout: float = 0.2, held_out: float = 0.075, seed: int = 0, log=None) -> PoseRefiner:  # fmt: skip
    """Fit a refiner on voted ``joints (N, 21, 3)`` mm with their statistics ``(N, 21, >= 13)`` against
    the ``truth (N, 21, 3)`` mm.  The loss is the mean joint distance (mm); a ``held_out`` share of
    the frames measures it before and after (:attr:`PoseRefiner.report`).  Seeded: the same
    inputs give the same refiner."""
    import torch

    joints, truth = np.asarray(joints, float), np.asarray(truth, float)
    x, _, rotation = refiner_inputs(joints, features)
    y = np.einsum("njk,nkl->njl", truth - joints, rotation).reshape(len(x), -1) / CORRECTION_SCALE_MM
    keep = np.isfinite(x).all(1) & np.isfinite(y).all(1)
    x, y = x[keep], y[keep]
    n = len(x)
    if n < 20:
        raise ValueError(f"refiner: {n} usable frames, too few to fit")
    rng = np.random.default_rng(seed)
    order = rng.permutation(n)
    n_val = max(1, int(held_out * n))
    val, fit = order[:n_val], order[n_val:]
    mean, std = x[fit].mean(0), x[fit].std(0)
    std[std < 1e-6] = 1.0
    xt = torch.from_numpy(((x - mean) / std).astype(np.float32))
    yt = torch.from_numpy(y.astype(np.float32))
    torch.manual_seed(seed)
    d_in = x.shape[1]
    net = torch.nn.Sequential(torch.nn.Linear(d_in, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, hidden), torch.nn.ReLU(),
                              torch.nn.Dropout(dropout), torch.nn.Linear(hidden, y.shape[1]))  # fmt: skip
    torch.nn.init.zeros_(net[-1].weight)  # starts as "no correction"
    torch.nn.init.zeros_(net[-1].bias)
    opt = torch.optim.AdamW(net.parameters(), lr=lr / 2, weight_decay=1e-4)
    per_epoch = -(-len(fit) // batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=epochs * per_epoch)
    gen = torch.Generator().manual_seed(seed)
    fit_t, val_t = torch.from_numpy(fit), torch.from_numpy(val)

    def joint_error(pred, target):
        return (target - pred).reshape(len(target), cv.N_HD_JOINTS, 3).norm(dim=-1) * CORRECTION_SCALE_MM

    for epoch in range(epochs):
        net.train()
        perm = fit_t[torch.randperm(len(fit), generator=gen)]
        for i in range(0, len(perm), batch):
            b = perm[i : i + batch]
            loss = joint_error(net(xt[b]), yt[b]).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
        if log is not None and (epoch + 1) % 10 == 0:
            net.eval()
            with torch.no_grad():
                log(f"refiner epoch {epoch + 1}/{epochs}: held-out error {joint_error(net(xt[val_t]), yt[val_t]).mean():.2f} mm")
    net.eval()
    with torch.no_grad():
        before = float(joint_error(torch.zeros_like(yt[val_t]), yt[val_t]).mean())
        after = float(joint_error(net(xt[val_t]), yt[val_t]).mean())
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    report = f"fitted on {len(fit)} frames; held-out {n_val} frames: {before:.2f} -> {after:.2f} mm"
    return PoseRefiner(mean, std, tuple(m.weight.detach().numpy().T.copy() for m in linears),
                       tuple(m.bias.detach().numpy().copy() for m in linears), report)  # fmt: skip


#: A worker process's estimator (``refiner_examples``).
_WORKER_ESTIMATOR = None


def _worker_init(weights: str) -> None:
    import torch

    from .estimator import DepthPoseEstimator

    torch.set_num_threads(1)
    global _WORKER_ESTIMATOR
    _WORKER_ESTIMATOR = _unrefined(DepthPoseEstimator.load(weights))


def _unrefined(estimator):
    """The same estimator without refiner and without a found threshold: every localised hand's
    votes (its confidence still picks between blobs, as at run time)."""
    estimator.refiner, estimator.found_threshold = None, 0.0
    return estimator


def _examples(seed: int, indices) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from .synth import SceneConfig, frame_rng, synth_frame

    est = _WORKER_ESTIMATOR
    scene = SceneConfig()
    n = len(indices)
    joints = np.full((n, cv.N_HD_JOINTS, 3), np.nan)
    feats = np.zeros((n, cv.N_HD_JOINTS, N_JOINT_FEATURES))
    truth = np.zeros((n, cv.N_HD_JOINTS, 3))
    for k, i in enumerate(indices):
        frame = synth_frame(frame_rng(seed, int(i)), scene)
        pose, f = est.estimate(frame.depth, frame.intrinsics, _features=True)
        truth[k] = frame.joints
        if pose.hand_found:
            joints[k], feats[k] = pose.joints, f[:, :N_JOINT_FEATURES]
    return joints, feats, truth


def refiner_examples(weights, n_frames: int, seed: int = 4711, workers: int = 1, progress: bool = False):
    """Voted joints, their statistics and the truth of ``n_frames`` simulated training-user frames
    (training scenes: occluders, distractors, both cameras), estimated by the network in ``weights``
    without a refiner.  Frames where the hand was not localised (median error over ``LOCALISED_MM``
    or no hand) are left out.  Returns ``(joints (M, 21, 3), features (M, 21, 13), truth (M, 21, 3))``
    mm; the same for any number of ``workers`` (processes)."""
    chunks = np.array_split(np.arange(n_frames), max(1, workers, -(-n_frames // 250)))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_frames, desc="refiner frames", unit="frame", mininterval=5.0, file=sys.stderr)
    parts = []
    if workers <= 1:
        _worker_init(str(weights))
        for c in chunks:
            parts.append(_examples(seed, c))
            if bar is not None:
                bar.update(len(c))
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # Spawned, not forked: the parent holds ONNX Runtime and torch thread pools.
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init, initargs=(str(weights),)) as pool:
            for c, part in zip(chunks, pool.map(_examples, [seed] * len(chunks), chunks)):
                parts.append(part)
                if bar is not None:
                    bar.update(len(c))
    if bar is not None:
        bar.close()
    joints, feats, truth = (np.concatenate(p) for p in zip(*parts))
    err = np.linalg.norm(joints - truth, axis=-1)
    with np.errstate(invalid="ignore"):
        localised = np.isfinite(joints).all(axis=(1, 2)) & (np.median(err, axis=1) < LOCALISED_MM)
    return joints[localised], feats[localised], truth[localised]
