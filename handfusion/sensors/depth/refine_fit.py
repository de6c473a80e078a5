"""Fitting the pose refiner (:class:`~.refine.PoseRefiner`): examples voted by a trained network on
simulated training-user frames, and the MLP fit (torch, imported when it runs).

``handfusion train-depth`` and ``calibrate-depth`` call it; tracking needs only :mod:`.refine`.
"""

from __future__ import annotations

import sys

import numpy as np

from ... import conventions as cv
from .estimator import DepthPoseEstimator
from .refine import CORRECTION_SCALE_MM, LOCALISED_MM, N_JOINT_FEATURES, PoseRefiner, refiner_inputs


def fit_pose_refiner(
    joints,
    features,
    truth,
    hidden: int = 256,
    epochs: int = 40,
    batch: int = 256,
    lr: float = 2e-3,
    dropout: float = 0.2,
    held_out: float = 0.075,
    seed: int = 0,
    log=None,
) -> PoseRefiner:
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
    net = torch.nn.Sequential(
        torch.nn.Linear(d_in, hidden),
        torch.nn.ReLU(),
        torch.nn.Linear(hidden, hidden),
        torch.nn.ReLU(),
        torch.nn.Dropout(dropout),
        torch.nn.Linear(hidden, y.shape[1]),
    )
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
    return PoseRefiner(
        mean,
        std,
        tuple(m.weight.detach().numpy().T.copy() for m in linears),
        tuple(m.bias.detach().numpy().copy() for m in linears),
        report,
    )


#: A worker process's estimator (``refiner_examples``).
_WORKER_ESTIMATOR = None


def _worker_init(weights: str) -> None:
    import torch

    torch.set_num_threads(1)
    global _WORKER_ESTIMATOR
    _WORKER_ESTIMATOR = _unrefined(DepthPoseEstimator.load(weights))


def _unrefined(estimator):
    """The same estimator without refiner and without a found threshold: every localised hand's
    votes (its confidence still picks between blobs, as at run time)."""
    estimator.refiner, estimator.found_threshold = None, 0.0
    return estimator


def _examples(seed: int, indices, cameras: str = "sr305") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from .synth.config import SceneConfig
    from .synth.frames import frame_rng, synth_frame

    est = _WORKER_ESTIMATOR
    scene = SceneConfig() if cameras == "sr305" else SceneConfig(cameras=cameras)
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


def refiner_examples(weights, n_frames: int, seed: int = 4711, workers: int = 1, progress: bool = False, cameras: str = "sr305"):
    """Voted joints, their statistics and the truth of ``n_frames`` simulated training-user frames
    (training scenes of ``cameras``, ``SceneConfig.cameras``: by default occluders, distractors, both
    SR30x cameras), estimated by the network in ``weights``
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
            parts.append(_examples(seed, c, cameras))
            if bar is not None:
                bar.update(len(c))
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # Spawned, not forked: the parent holds ONNX Runtime and torch thread pools.
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init, initargs=(str(weights),)) as pool:
            for c, part in zip(chunks, pool.map(_examples, [seed] * len(chunks), chunks, [cameras] * len(chunks))):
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
