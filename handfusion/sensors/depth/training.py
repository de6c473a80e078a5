"""Training the dense-regression network on simulated frames, with checkpoints and resume.

Frames are generated on the fly (:func:`~.synth.synth_frame`; frame ``i`` of a run is seeded by
``(seed, i)`` so a resumed run continues the same stream), cropped about the true palm centre
plus a random offset (the localiser's error), and turned into dense targets (Wan et al.):
a 2D heat map with linear fall-off over ``radius_px`` output pixels, a 3D heat map
``max(0, 1 - d / r)`` of each pixel's distance ``d`` to the joint (r = 80 mm) and the unit vector
to the joint (supervised where ``d < r``).  L2 loss on all maps of every stack.

The learning rate follows a cosine from ``lr`` to 0 over ``max(step / steps, elapsed / budget)``,
so a wall-clock budget ends the run on a decayed rate.  At the end the weights file is written,
the network exported beside it for ONNX Runtime (``.onnx``) with its runtime file (``.npz``,
:mod:`.runtime`), the pose refiner fitted
(:mod:`.refine`), the vote-based confidence calibrated on the refined joints
(:func:`~.confidence_fit.calibrate_confidence`) and the weights file rewritten with both.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from .cpu_layout import training_layout
from .crop import Crop, CropConfig, crop_hand
from .network import N_JOINTS, DenseRegressionNet, count_parameters, export_onnx, model_from_onnx, split_maps, weights_fingerprint
from .refine import DEFAULT_FRAMES as REFINER_FRAMES
from .runtime import WEIGHTS_FORMAT, NetConfig, read_runtime_file, write_runtime_file
from .synth.backgrounds import _backgrounds, background_files
from .synth.config import SceneConfig
from .synth.frames import frame_rng, synth_frame


@dataclass(frozen=True)
class TrainConfig:
    """Training settings (mm, minutes)."""

    steps: int = 200000
    budget_minutes: float = 105.0  # with the refiner's 11 min: 1 h 56 min on 2 cores
    batch: int = 32
    lr: float = 2e-3
    warmup_steps: int = 150
    weight_decay: float = 1e-4
    seed: int = 0
    offset_radius_mm: float = 80.0
    heatmap_radius_px: float = 4.0
    jitter_mm: tuple[float, float] = (8.0, 22.0)  # crop-centre offset sd: small / large (40 % of frames)
    checkpoint_minutes: float = 3.0
    net: NetConfig = field(default_factory=lambda: NetConfig(stem=16, width=48, levels=(64, 96, 96)))
    crop: CropConfig = field(default_factory=CropConfig)
    cameras: str = "sr305"  # SceneConfig.cameras: "sr305" (the shipped model's data), "random" or "mixed"
    backgrounds: str | None = None  # a folder of real depth PNGs composited behind the hands
    background_unit_mm: float = 0.125
    # A trained network the run starts from (a fine-tune: its .pt, or its runtime file beside its ONNX export), else seeded random weights.
    init: str | None = None

    def scene(self) -> SceneConfig:
        """The training frames' :class:`~.synth.SceneConfig` (the default: the shipped model's)."""
        if self.cameras == "sr305" and not self.backgrounds:
            return SceneConfig()
        files = background_files(self.backgrounds) if self.backgrounds else ()
        return SceneConfig(cameras=self.cameras, backgrounds=files, background_unit_mm=self.background_unit_mm)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["net"] = self.net.to_dict()
        d["jitter_mm"] = list(self.jitter_mm)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = {"init": None, **d}  # checkpoints written before fine-tunes existed
        d["net"] = NetConfig.from_dict(d["net"])
        d["crop"] = CropConfig(**d["crop"])
        d["jitter_mm"] = tuple(d["jitter_mm"])
        return cls(**d)


def training_sample(rng: np.random.Generator, scene: SceneConfig, crop: CropConfig, jitter_mm=(8.0, 22.0)):
    """``(Crop, joints (21, 3) mm rel. crop centre, grid (21, 2) output-grid (col, row))`` of one frame."""
    sd = jitter_mm[1] if rng.random() < 0.4 else jitter_mm[0]
    offset = np.clip(rng.normal(0.0, sd, 3), -3.0 * sd, 3.0 * sd)
    frame = synth_frame(rng, scene, window_offset=offset, window_half_mm=crop.half_mm)
    centre = frame.palm + offset
    depth = frame.depth.astype(np.float32) * np.float32(frame.intrinsics.depth_unit_mm)
    c = crop_hand(depth, frame.intrinsics, centre, crop)
    grid = c.grid_from_pixels(frame.intrinsics.project(frame.joints), crop.out_size)
    return c, (frame.joints - c.centre).astype(np.float32), grid.astype(np.float32), frame


def collate(samples) -> dict[str, torch.Tensor]:
    """Stack ``training_sample`` outputs into tensors."""
    crops: list[Crop] = [s[0] for s in samples]
    return {
        "image": torch.from_numpy(np.stack([c.image for c in crops])[:, None]),
        "points": torch.from_numpy(np.stack([c.points for c in crops])),
        "valid": torch.from_numpy(np.stack([c.valid for c in crops])),
        "joints": torch.from_numpy(np.stack([s[1] for s in samples])),
        "grid": torch.from_numpy(np.stack([s[2] for s in samples])),
    }


def dense_targets(points, valid, joints, grid, r_mm: float = 80.0, radius_px: float = 4.0):
    """Targets of a batch: hm2d ``(B, 21, s, s)``, hm3d ``(B, 21, s, s)``, vectors ``(B, 21, 3, s, s)``
    and the vector mask ``(B, 21, s, s)``, from ``points (B, s, s, 3)`` mm, ``valid (B, s, s)``,
    ``joints (B, 21, 3)`` mm and ``grid (B, 21, 2)`` output-grid coordinates."""
    b, s = points.shape[:2]
    diff = joints[:, :, None, None, :] - points[:, None]  # (B, 21, s, s, 3)
    dist = diff.norm(dim=-1)
    v = valid[:, None].float()
    hm3 = (1.0 - dist / r_mm).clamp_min(0.0) * v
    vec = (diff / dist.clamp_min(1e-3)[..., None]).permute(0, 1, 4, 2, 3)
    mask = (dist < r_mm).float() * v
    ax = torch.arange(s, dtype=points.dtype)
    dx = ax[None, None, None, :] - grid[..., 0, None, None]
    dy = ax[None, None, :, None] - grid[..., 1, None, None]
    hm2 = (1.0 - torch.sqrt(dx * dx + dy * dy) / radius_px).clamp_min(0.0)
    return hm2, hm3, vec, mask


def dense_loss(outputs: list[torch.Tensor], batch: dict, r_mm: float, radius_px: float) -> torch.Tensor:
    """L2 over all maps of every stack, summed over pixels, averaged over frames and joints."""
    hm2_t, hm3_t, vec_t, mask = dense_targets(batch["points"], batch["valid"], batch["joints"], batch["grid"], r_mm, radius_px)
    norm = hm2_t.shape[0] * N_JOINTS
    total = 0.0
    for out in outputs:
        hm2, hm3, vec = split_maps(out)
        total = (
            total + (((hm2 - hm2_t) ** 2).sum() + ((hm3 - hm3_t) ** 2).sum() + (((vec - vec_t) ** 2).sum(2) * mask).sum()) / norm
        )
    return total


class GeneratedBatches(torch.utils.data.Dataset):
    """Item ``s``: the collated batch of training step ``s`` (frames ``s * batch ... (s + 1) * batch - 1``
    of the seed's stream), so any number of loader processes yields the same batches in order."""

    def __init__(self, config: TrainConfig, scene: SceneConfig):
        self.config, self.scene = config, scene

    def __len__(self) -> int:
        return self.config.steps

    def __getitem__(self, step: int) -> dict[str, torch.Tensor]:
        c = self.config
        base = int(step) * c.batch
        return collate([training_sample(frame_rng(c.seed, base + k), self.scene, c.crop, c.jitter_mm) for k in range(c.batch)])


def _single_thread_worker(_worker_id: int) -> None:
    torch.set_num_threads(1)


def _generated_batches(config: TrainConfig, scene: SceneConfig, first_step: int, workers: int):
    """Batches from step ``first_step`` on, generated in ``workers`` processes beside the training
    (0: in this process, between steps)."""
    data = GeneratedBatches(config, scene)
    steps = range(first_step, config.steps)
    if workers <= 0:
        return (data[s] for s in steps)
    loader = torch.utils.data.DataLoader(
        data, batch_size=None, sampler=steps, num_workers=workers, prefetch_factor=2, worker_init_fn=_single_thread_worker
    )
    return iter(loader)


def _lr_factor(progress: float, step: int, warmup: int) -> float:
    warm = min(1.0, (step + 1) / max(1, warmup))
    return warm * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def _save_atomic(obj, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def save_weights(payload: dict, path) -> None:
    """Write a weights file (atomically) and its torch-free runtime file beside it (:mod:`.runtime`)."""
    path = Path(path)
    _save_atomic(payload, path)
    write_runtime_file(payload, weights_fingerprint(payload["state_dict"]), path)


def weights_payload(model: DenseRegressionNet, config: TrainConfig, training: dict, calibration: dict | None) -> dict:
    """What a weights file holds (plain types and tensors: loads with ``weights_only=True``); the
    pose refiner is added by :func:`fit_refiner_and_confidence`."""
    return {
        "format": WEIGHTS_FORMAT,
        "net": config.net.to_dict(),
        "crop": asdict(config.crop),
        "offset_radius_mm": config.offset_radius_mm,
        "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()},
        "calibration": calibration,
        "refiner": None,
        "training": training,
    }


def fit_refiner_and_confidence(
    weights_path,
    refiner_frames: int = REFINER_FRAMES,
    calibrate_frames: int = 400,
    workers: int = 1,
    progress: bool = True,
    log=print,
    seed: int = 4711,
    cameras: str = "sr305",
) -> None:
    """Fit the pose refiner (:mod:`.refine`) on ``refiner_frames`` simulated frames, then calibrate
    the confidence on the refined joints, and rewrite the weights file with both (the network's
    weights, and so its ONNX export, stay as they are).  ``refiner_frames=0`` keeps the refiner
    the file has (a new network's: none), ``calibrate_frames=0`` the calibration.  ``cameras``: the
    frames' ``SceneConfig.cameras`` (a network trained on randomised cameras is fitted on them).
    A runtime file (``W.npz`` beside its ONNX export; a model shipped without its ``.pt``) is
    refitted the same way, torch-free network and all, and rewritten for the same weights."""
    from .confidence_fit import calibrate_confidence
    from .estimator import DepthPoseEstimator, read_weights
    from .refine_fit import fit_pose_refiner, refiner_examples

    weights_path = Path(weights_path)
    runtime = weights_path.suffix in (".npz", ".onnx")
    # A missing or foreign file: FileNotFoundError / ValueError naming it.
    payload = read_runtime_file(weights_path) if runtime else read_weights(weights_path)

    def save():
        if runtime:
            write_runtime_file(payload, payload["fingerprint"], weights_path)
        else:
            save_weights(payload, weights_path)

    if refiner_frames > 0:
        t0 = time.perf_counter()
        joints, features, truth = refiner_examples(weights_path, refiner_frames, seed, workers, progress, cameras)
        refiner = fit_pose_refiner(joints, features, truth, log=log)
        payload["refiner"] = refiner.to_dict()
        log(f"pose refiner {refiner.report} ({(time.perf_counter() - t0) / 60:.1f} min, {refiner_frames} frames simulated)")
    save()
    if calibrate_frames > 0:
        est = DepthPoseEstimator.load(weights_path)
        calibration, report = calibrate_confidence(est, calibrate_frames, progress=progress, cameras=cameras)
        payload["calibration"] = calibration
        save()
        log(f"confidence calibrated on {calibrate_frames} frames: {report}")


def _read_any_weights(path: Path) -> dict:
    """A weights file's payload, or a runtime file's (``.npz`` / ``.onnx``: no ``state_dict``);
    a missing or foreign file: FileNotFoundError / ValueError naming it."""
    if path.suffix in (".npz", ".onnx"):
        return read_runtime_file(path)
    from .estimator import read_weights

    return read_weights(path)


def started_from(path) -> dict:
    """What a run from the weights ``path`` records of them: ``{"weights": file name, "training":
    their own training record}`` (which may hold what they started from in turn; None where the
    file can no longer be read, as when a resumed run's starting file has gone)."""
    try:
        training = _read_any_weights(Path(path)).get("training")
    except (OSError, ValueError):
        training = None
    return {"weights": Path(path).name, "training": training}


def init_weights(model: DenseRegressionNet, config: TrainConfig, path) -> None:
    """Load the network weights of the weights file ``path`` into ``model`` (of shape ``config.net``);
    a file of another network shape or crop: ValueError naming both.

    A model shipped without its ``.pt`` (a runtime file ``W.npz`` and its export ``W.onnx``, such
    as ``mixed-cameras``) is rebuilt from the export (:func:`~.network.model_from_onnx`), its batch
    norms from the statistics of this run's first batch."""
    path = Path(path)
    payload = _read_any_weights(path)
    theirs = NetConfig.from_dict(payload["net"])
    if theirs != config.net:
        raise ValueError(f"{path}: the starting weights are a network of {theirs}, this run trains {config.net}")
    if payload["crop"] != asdict(config.crop):
        raise ValueError(
            f"{path}: the starting weights were trained on crops {payload['crop']}, this run makes {asdict(config.crop)}"
        )
    if "state_dict" in payload:
        model.load_state_dict(payload["state_dict"])
        return
    onnx = path.with_suffix(".onnx")
    if not onnx.exists():
        raise FileNotFoundError(f"{onnx}: the runtime file {path.name} needs its network's export beside it")
    images = GeneratedBatches(config, config.scene())[0]["image"]
    model.load_state_dict(model_from_onnx(onnx, config.net, images).state_dict())


def train(
    config: TrainConfig,
    workdir,
    weights_path,
    resume: bool = False,
    progress: bool = True,
    calibrate_frames: int = 400,
    log=print,
    frames=None,
    workers: int | None = None,
    threads: int = 1,
    refiner_frames: int = REFINER_FRAMES,
) -> Path:
    """Train (or resume) in ``workdir`` (checkpoints, log) and write the weights to ``weights_path``.

    Resuming keeps the checkpoint's settings except ``steps`` and ``budget_minutes`` (taken from
    ``config``, so a run can be extended); a finished run resumed only refits the refiner and the
    confidence and rewrites.
    ``frames``: prepared frames (:class:`handfusion.sensors.depth.prepared_frames.FrameShards`) instead of frames
    generated here; step ``s`` takes frames ``s * batch ... (s + 1) * batch - 1`` of the set (round
    it again past its end), the frames the same seed generates here.
    ``workers``: processes generating frames while the network trains (default: one if the machine
    has a second core, else none); ``threads``: torch threads of the training itself.  Neither
    changes which frames a step sees.  After the network: the pose refiner on ``refiner_frames``
    frames and the confidence on ``calibrate_frames`` (:func:`fit_refiner_and_confidence`).
    """
    if workers is None:
        workers = 1 if (os.cpu_count() or 1) > 1 else 0
    torch.set_num_threads(max(1, int(threads)))
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    ckpt_path = workdir / "checkpoint.pt"
    torch.manual_seed(config.seed)  # the starting weights too derive from the seed: a run is reproducible
    model = DenseRegressionNet(config.net)
    if config.init and not resume:
        init_weights(model, config, config.init)
        log(f"starting from the weights of {config.init}")
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    step, elapsed, history = 0, 0.0, []
    if resume:
        if not ckpt_path.exists():
            raise FileNotFoundError(f"{ckpt_path}: no checkpoint to resume from")
        ckpt = torch.load(ckpt_path, weights_only=True)
        saved = TrainConfig.from_dict(json.loads(ckpt["config"]))
        # The run keeps its network, data and schedule; only its length may be extended.
        config = TrainConfig.from_dict({**saved.to_dict(), "steps": config.steps, "budget_minutes": config.budget_minutes})
        model = DenseRegressionNet(config.net)
        model.load_state_dict(ckpt["model"])
        opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        opt.load_state_dict(ckpt["optimizer"])
        step, elapsed, history = int(ckpt["step"]), float(ckpt["elapsed_s"]), json.loads(ckpt["history"])
        log(f"resumed at step {step} ({elapsed / 60:.1f} min trained)")
    lineage = started_from(config.init) if config.init else None  # read now, not after hours of training
    log(f"network: {count_parameters(model)} parameters, {config.net}")
    if frames is not None:
        frames.check(config)
        log(f"training on {len(frames)} prepared frames from {frames.folder} (seed {frames.seed})")
    scene = config.scene()  # a bad backgrounds folder or file: ValueError naming it, before any training step
    if scene.backgrounds:
        _backgrounds(scene.backgrounds, float(scene.background_unit_mm))
        log(f"real backgrounds: {len(scene.backgrounds)} frames from {config.backgrounds}")
    if scene.cameras != "sr305":
        log(f"cameras: {scene.cameras}")
    budget_s = config.budget_minutes * 60.0

    def save():
        _save_atomic(
            {
                "config": json.dumps(config.to_dict()),
                "model": model.state_dict(),
                "optimizer": opt.state_dict(),
                "step": step,
                "elapsed_s": elapsed,
                "history": json.dumps(history),
            },
            ckpt_path,
        )

    # Channels-last trains faster on a CPU (oneDNN), but for the 1x1 strided convolutions that
    # would crash it on this CPU (see cpu_layout); the weights saved are the same in any layout.
    with training_layout(model) as plain:
        log("layout: channels-last" + (f", plain for {', '.join(plain)}" if plain else ""))
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=config.steps, initial=step, desc="train-depth", unit="step", mininterval=5.0)
        model.train()
        last_ckpt = time.perf_counter()
        t_start = time.perf_counter() - elapsed
        losses = []
        source = None if frames is not None else _generated_batches(config, scene, step, workers)
        while step < config.steps and elapsed < budget_s:
            progress_frac = max(step / config.steps, elapsed / budget_s)
            for g in opt.param_groups:
                g["lr"] = config.lr * _lr_factor(progress_frac, step, config.warmup_steps)
            base = step * config.batch
            if frames is not None:
                batch = frames.batch(np.arange(base, base + config.batch))
            else:
                batch = next(source)
            image = batch["image"].contiguous(memory_format=torch.channels_last)
            loss = dense_loss(model(image), batch, config.offset_radius_mm, config.heatmap_radius_px)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            elapsed = time.perf_counter() - t_start
            losses.append(float(loss.detach()))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{np.mean(losses[-50:]):.3f}", min=f"{elapsed / 60:.1f}")
            if step % 100 == 0:
                history.append({"step": step, "minutes": elapsed / 60.0, "loss": float(np.mean(losses[-100:]))})
                log(f"step {step}  {elapsed / 60:.1f} min  loss {history[-1]['loss']:.4f}  lr {opt.param_groups[0]['lr']:.2e}")
            if time.perf_counter() - last_ckpt > config.checkpoint_minutes * 60.0:
                save()
                last_ckpt = time.perf_counter()
        if bar is not None:
            bar.close()
        del source  # stops the loader's processes
    save()
    training = {
        "steps": step,
        "frames": step * config.batch,
        "minutes": elapsed / 60.0,
        "final_loss": history[-1]["loss"] if history else None,
        "config": json.dumps(config.to_dict()),
        "data": str(frames.folder) if frames is not None else "generated",
    }
    if lineage is not None:  # the runs before this one, so the file says all the training it holds
        training["started_from"] = lineage
    weights_path = Path(weights_path)
    save_weights(weights_payload(model, config, training, None), weights_path)
    log(f"trained {step} steps ({step * config.batch} frames) in {elapsed / 60:.1f} min -> {weights_path}")
    onnx_path = weights_path.with_suffix(".onnx")
    try:
        export_onnx(model, onnx_path)
        log(f"exported for ONNX Runtime -> {onnx_path}")
    except ImportError as exc:  # the estimator runs the torch model instead
        onnx_path.unlink(missing_ok=True)  # an older export would not match these weights
        log(f"no ONNX export ({exc.name} is not installed: pip install 'handfusion[train]'); the torch model will run")
    fit_refiner_and_confidence(
        weights_path, refiner_frames, calibrate_frames, os.cpu_count() or 1, progress, log, cameras=config.cameras
    )
    return weights_path
