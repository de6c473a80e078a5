"""Training glove models: closed-form ridge (numpy) and the layout network (torch, only here).

``handfusion train-glove`` runs :func:`train_default_models`: a multi-user simulated dataset
(users :data:`~.data.TRAIN_USERS`, several fresh wearings each), then both models.  Inference
never needs torch: the trained network is exported to :class:`~.model.LayoutGloveModel` arrays.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, replace

import numpy as np

from ... import conventions as cv
from ...errors import MissingExtraError
from ...sim.glove.layout import SensorLayout
from ...sim.glove.simulator import GloveSimulator
from .data import TRAIN_USERS, simulate_dataset
from .model import GloveModel, LayoutGloveModel, RidgeGloveModel
from .normalisation import NormalisationSettings, SensorResponse, normalise_wears

#: ``E[log chi^2_1]``: the mean of the log of a squared standard normal.
_LOG_CHI2_MEAN = -1.2703628454614782


def sensor_graph(positions, k: int = 6, length_scale_mm: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
    """Neighbourhoods of sensors at ``positions (S, 2)`` mm.

    Returns ``neighbours (S, k + 1)`` (each sensor first, then its ``k`` nearest) and the
    row-normalised ``adjacency (S, S)``: Gaussian weights ``exp(-(d / length_scale)^2)`` over each
    sensor's ``k`` nearest neighbours and itself.
    """
    p = np.asarray(positions, float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
        raise ValueError(f"sensor positions must be (S >= 2, 2) mm, got shape {p.shape}")
    k = min(int(k), len(p) - 1)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    order = np.argsort(d + np.diag(np.full(len(p), -1.0)), axis=1, kind="stable")  # self first
    neighbours = order[:, : k + 1]
    adjacency = np.zeros_like(d)
    rows = np.arange(len(p))[:, None]
    adjacency[rows, neighbours] = np.exp(-((d[rows, neighbours] / length_scale_mm) ** 2))
    adjacency /= adjacency.sum(axis=1, keepdims=True)
    return neighbours, adjacency


def reading_limits(readings, margin: float = 0.5) -> np.ndarray:
    """``(S, 2)`` pF: each sensor's 0.1-99.9 % range widened by ``margin`` times its width."""
    x = np.asarray(readings, float)
    lo, hi = np.percentile(x, [0.1, 99.9], axis=0)
    span = np.maximum(hi - lo, 1e-6)
    return np.stack([lo - margin * span, hi + margin * span], axis=1)


def _standardisation(readings) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(readings, float)
    return x.mean(axis=0), np.maximum(x.std(axis=0), 1e-9)


def _ridge_solve(features, targets, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form ridge with an unpenalised intercept: ``(F, D)`` weights and ``(D,)`` bias."""
    f_mean, t_mean = features.mean(axis=0), targets.mean(axis=0)
    fc = features - f_mean
    gram = fc.T @ fc
    gram[np.diag_indices_from(gram)] += lam * len(features)
    w = np.linalg.solve(gram, fc.T @ (targets - t_mean))
    return w, t_mean - f_mean @ w


def _square_features(z, square: bool) -> np.ndarray:
    return np.concatenate([z, z * z], axis=1) if square else z


def fit_wear_affines(
    z,
    angles,
    groups,
    square: bool = True,
    lam: float = 1e-4,
    prior: float = 1.0,
    rounds: int = 4,
    steps: int = 3,
    frames_per_wear: int = 600,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each training wearing's input affine, and the ridge head that is exact under them.

    Alternating least squares on standardised readings ``z (n, S)``, ``angles (n, D)`` rad and
    wearing ids ``groups (n,)`` (0 .. G-1): the ridge head on ``gain[g] z + offset[g]``, then each
    wearing's gain and offset by Gauss-Newton (``steps``, on up to ``frames_per_wear`` frames, prior
    precision ``prior`` at the identity); the gains average 1 and the offsets 0 over wearings.
    Returns ``gain (G, S)``, ``offset (G, S)``, head ``(F, D)`` and bias ``(D,)``.
    """
    z = np.asarray(z, float)
    y = np.asarray(angles, float)
    groups = np.asarray(groups)
    n, s = z.shape
    n_groups = int(groups.max()) + 1
    gain, offset = np.ones((n_groups, s)), np.zeros((n_groups, s))
    order = np.argsort(groups, kind="stable")
    bounds = np.searchsorted(groups[order], np.arange(n_groups + 1))
    rng = np.random.default_rng(0)
    w = b = None
    for _ in range(rounds):  # alternations
        zc = gain[groups] * z + offset[groups]
        w, b = _ridge_solve(_square_features(zc, square), y, lam)
        w_lin, w_sq = w[:s], (w[s:] if square else np.zeros_like(w))
        for g in range(n_groups):  # wearings: each a small Gauss-Newton problem
            rows = order[bounds[g] : bounds[g + 1]]
            if len(rows) > frames_per_wear:
                rows = rng.choice(rows, frames_per_wear, replace=False)
            zz, yy = z[rows], y[rows]
            a, o = gain[g].copy(), offset[g].copy()
            for _step in range(steps):
                zc = a * zz + o
                r = yy - (_square_features(zc, square) @ w + b)
                jz = w_lin.T[None] + 2.0 * zc[:, None, :] * w_sq.T[None]  # (m, D, S)
                jac = np.concatenate([jz * zz[:, None, :], jz], axis=2).reshape(-1, 2 * s)
                hess = jac.T @ jac + prior * np.eye(2 * s)
                grad = jac.T @ r.ravel() - prior * np.concatenate([a - 1.0, o])
                step = np.linalg.solve(hess, grad)
                a, o = a + step[:s], o + step[s:]
            gain[g], offset[g] = a, o
        mean_gain, mean_offset = gain.mean(axis=0), offset.mean(axis=0)
        gain, offset = gain / mean_gain, (offset - mean_offset) / mean_gain
    zc = gain[groups] * z + offset[groups]
    w, b = _ridge_solve(_square_features(zc, square), y, lam)
    return gain, offset, w, b


def _impute_var(model: GloveModel, z, ok, angles, max_frames: int = 20000, rng=None) -> np.ndarray:
    """``(S, D)`` rad^2: extra squared error of each output when each sensor is flagged, less
    what the variance head already predicts for it."""
    rng = np.random.default_rng(0) if rng is None else rng
    if len(z) > max_frames:
        pick = rng.choice(len(z), max_frames, replace=False)
        z, ok, angles = z[pick], ok[pick], angles[pick]
    both = np.concatenate([model.head_weight, model.logvar_weight], axis=1)
    d = model.n_outputs

    def run(mask):
        out = model.features(z, mask) @ both
        err = ((out[:, :d] + model.head_bias - angles) ** 2).mean(axis=0)
        var = np.exp(np.clip(out[:, d:] + model.logvar_bias, -30.0, 10.0)).mean(axis=0)
        return err, var

    err0, var0 = run(ok)
    extra = np.zeros((model.n_sensors, d))
    for s in range(model.n_sensors):  # one pass per sensor, each vectorised over frames
        mask = ok.copy()
        mask[:, s] = False
        err, var = run(mask)
        extra[s] = np.maximum((err - err0) - (var - var0), 0.0)
    return extra


def _finish(cls, common: dict, z, ok, angles, **specific) -> GloveModel:
    """Build the model once with no imputation cost, measure it, and build it again."""
    s, d = z.shape[1], angles.shape[1]
    draft = cls(**common, impute_var=np.zeros((s, d)), **specific)
    return cls(**common, impute_var=_impute_var(draft, z, ok, angles), **specific)


def _common(readings, angles, sensor_names, output_names, info) -> tuple[dict, np.ndarray, np.ndarray]:
    x = np.asarray(readings, float)
    y = np.asarray(angles, float)
    if x.ndim != 2 or y.ndim != 2 or len(x) != len(y) or len(x) < 10:
        raise ValueError(f"training needs readings (n, S) and angles (n, D) with n >= 10, got {x.shape} and {y.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("training readings and angles must be finite")
    sensor_names = tuple(sensor_names) if sensor_names is not None else tuple(f"s{i}" for i in range(x.shape[1]))
    output_names = tuple(output_names) if output_names is not None else tuple(f"y{i}" for i in range(y.shape[1]))
    if len(sensor_names) != x.shape[1] or len(output_names) != y.shape[1]:
        raise ValueError(
            f"{len(sensor_names)} sensor names for {x.shape[1]} sensors, {len(output_names)} output names for {y.shape[1]} outputs"
        )
    mean, scale = _standardisation(x)
    common = dict(
        sensor_names=sensor_names,
        output_names=output_names,
        input_mean=mean,
        input_scale=scale,
        reading_limits=reading_limits(x),
        output_range=np.percentile(y, [1.0, 99.0], axis=0).T,
        info=dict(info or {}),
        offset_sd=np.zeros(x.shape[1]),
    )
    return common, (x - mean) / scale, y


def fit_ridge_model(
    readings,
    angles,
    sensor_names=None,
    output_names=None,
    groups=None,
    lam: float = 1e-4,
    square: bool = True,
    info=None,
    affines=None,
    offset_noise: float = 0.5,
    seed: int = 0,
) -> RidgeGloveModel:
    """Ridge regression of ``angles (n, D)`` rad on ``readings (n, S)`` (standardised, and squared).

    ``lam`` is the ridge penalty per frame on standardised features.  The variance head regresses
    the log squared residuals on the same features.  With wearing ids ``groups (n,)`` the
    calibration heads are trained on readings normalised per wearing (:func:`fit_wear_affines`,
    or the given ``affines = (gain, offset)``), plus a copy with random offsets of
    ``offset_noise`` times the offsets' spread between wearings (robustness to drift after
    calibration); without, they equal the heads.  Generic in ``S`` and ``D``.
    """
    common, z, y = _common(readings, angles, sensor_names, output_names, info)
    feats = _square_features(z, square)
    w, b = _ridge_solve(feats, y, lam)
    resid = feats @ w + b - y
    lw, lb = _ridge_solve(feats, np.log(resid * resid + 1e-10), lam)
    lb = lb - _LOG_CHI2_MEAN
    cw, cb, clw, clb = w, b, lw, lb
    if groups is not None:
        groups = np.asarray(groups)
        if affines is None:
            gain, offset, cw, cb = fit_wear_affines(z, y, groups, square, lam)
        else:
            gain, offset = affines
        common["offset_sd"] = offset.std(axis=0)
        zc = gain[groups] * z + offset[groups]
        if offset_noise > 0:
            rng = np.random.default_rng(seed)
            noisy = zc + offset_noise * common["offset_sd"] * rng.standard_normal(zc.shape)
            cw, cb = _ridge_solve(_square_features(np.concatenate([zc, noisy]), square), np.concatenate([y, y]), lam)
        elif affines is not None:
            cw, cb = _ridge_solve(_square_features(zc, square), y, lam)
        cfeats = _square_features(zc, square)
        cres = cfeats @ cw + cb - y
        clw, clb = _ridge_solve(cfeats, np.log(cres * cres + 1e-10), lam)
        clb = clb - _LOG_CHI2_MEAN
    cov = np.cov(z, rowvar=False) + 1e-6 * np.eye(z.shape[1])
    ok = np.ones(z.shape, bool)
    return _finish(
        RidgeGloveModel,
        common,
        z,
        ok,
        y,
        head_weight=w,
        head_bias=b,
        logvar_weight=lw,
        logvar_bias=lb,
        calib_weight=cw,
        calib_bias=cb,
        calib_logvar_weight=clw,
        calib_logvar_bias=clb,
        precision=np.linalg.inv(cov),
        square=square,
    )


def fit_wear_normalised(
    fit, readings, angles, wears, *args, settings: NormalisationSettings = NormalisationSettings(), **kwargs
) -> GloveModel:
    """A model that reads per-wear normalised readings (:mod:`.normalisation`), trained by ``fit``
    (:func:`fit_ridge_model` or :func:`fit_layout_model`, with ``*args`` and ``**kwargs``).

    Each training wear ``wears (n,)`` (0 .. W-1) is normalised by its own readings; frames with a
    sensor faulty in their wear are left out.  The wears also serve as ``groups`` (the calibration
    heads).  Use the result with :meth:`~.model.GloveModel.for_wear`.
    """
    u, y, groups, typical, norms = _wear_normalised(readings, angles, wears, settings)
    model = replace(fit(u, y, *args, groups=groups, **kwargs), wear_normalisation_pf=typical)
    return model.with_response(SensorResponse.fit(u, y, norms))


def wear_normalised_frames(readings, angles, wears, settings: NormalisationSettings = NormalisationSettings()):
    """Training frames normalised per wear: ``u (m, S)``, ``angles (m, D)``, wear ids ``(m,)``
    (0 .. W'-1) and the wears' median normalisation ``(S, 2)`` pF (midrange, range).

    Frames with a sensor faulty in their wear are left out.
    """
    return _wear_normalised(readings, angles, wears, settings)[:4]


def _wear_normalised(readings, angles, wears, settings):
    wears = np.asarray(wears)
    u, norms = normalise_wears(readings, wears, settings)
    keep = np.all(np.isfinite(u), axis=1)
    if keep.sum() < 10:
        raise ValueError("too few training frames without a faulty sensor in their wear")
    _, groups = np.unique(wears[keep], return_inverse=True)
    typical = np.nanmedian([np.stack([n.midrange_pf, n.range_pf], axis=1) for n in norms], axis=0)
    return u[keep], np.asarray(angles, float)[keep], groups, typical, norms


@dataclass(frozen=True)
class LayoutConfig:
    """Size and training of the layout network (see :class:`~.model.LayoutGloveModel`)."""

    neighbours: int = 6
    length_scale_mm: float = 15.0
    channels: int = 16
    hidden: int = 128
    epochs: int = 10
    batch: int = 512
    learning_rate: float = 3e-3
    #: Share of training frames with one or two sensors masked (robustness to bad sensors).
    mask_share: float = 0.3
    #: Share of training frames normalised by their wearing's input affine (for the calibration heads).
    canonical_share: float = 0.5
    #: Random offsets on the normalised frames, times the offsets' spread between wearings (drift).
    offset_noise: float = 0.5
    nll_weight: float = 0.01
    #: Torch threads; 0 picks 1 on a busy machine, else up to 2 (more only thrash on small matrices).
    threads: int = 0


def _torch_threads(requested: int) -> int:
    if requested > 0:
        return requested
    try:
        busy = os.getloadavg()[0] > 0.5
    except OSError:
        busy = True
    return 1 if busy else max(1, min(2, os.cpu_count() or 1))


def fit_layout_model(
    readings,
    angles,
    positions,
    sensor_names=None,
    output_names=None,
    groups=None,
    affines=None,
    config: LayoutConfig = LayoutConfig(),
    seed: int = 0,
    progress: bool = False,
    info=None,
) -> LayoutGloveModel:
    """Train the layout network on ``readings (n, S)`` pF and ``angles (n, D)`` rad (needs torch).

    ``positions (S, 2)`` mm places the sensors on the glove.  With wearing ids ``groups (n,)`` and
    their input affines ``affines = (gain (G, S), offset (G, S))`` (:func:`fit_wear_affines`), a
    share of the frames is normalised by its wearing's affine and trains the calibration heads;
    the rest, raw, train the heads.  Adam with a one-cycle learning rate, mean squared error plus
    a small Gaussian likelihood term for the variance heads.
    """
    try:
        import torch
    except ImportError:
        raise MissingExtraError("torch") from None
    common, z, y = _common(readings, angles, sensor_names, output_names, info)
    s, d = z.shape[1], y.shape[1]
    if groups is not None and affines is not None:
        common["offset_sd"] = np.asarray(affines[1], float).std(axis=0)
    nbr, adj = sensor_graph(positions, config.neighbours, config.length_scale_mm)
    k1, c, h = nbr.shape[1], config.channels, config.hidden
    torch.manual_seed(seed)
    torch.set_num_threads(_torch_threads(config.threads))
    canonical = groups is not None and affines is not None

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.nbr = torch.as_tensor(nbr)
            self.adj = torch.as_tensor(adj, dtype=torch.float32)
            self.w1 = torch.nn.Parameter(torch.randn(s, 2 * k1, c) * math.sqrt(2.0 / (2 * k1)))
            self.b1 = torch.nn.Parameter(torch.zeros(s, c))
            self.u2 = torch.nn.Linear(c, c)
            self.v2 = torch.nn.Linear(c, c, bias=False)
            self.b2 = torch.nn.Parameter(torch.zeros(s, c))
            self.fc = torch.nn.Linear(s * c, h)
            self.heads = torch.nn.Linear(h, 4 * d)  # head, logvar, calibration head, its logvar

        def forward(self, zb, mb):
            x = torch.stack([zb * mb, mb], dim=-1)[:, self.nbr].reshape(len(zb), s, 2 * k1)
            h1 = torch.relu(torch.einsum("nsk,skc->nsc", x, self.w1) + self.b1)
            h2 = torch.relu(self.u2(h1) + self.v2(torch.einsum("st,ntc->nsc", self.adj, h1)) + self.b2)
            return self.heads(torch.relu(self.fc(h2.reshape(len(zb), s * c))))

    net = Net()
    zt = torch.as_tensor(z, dtype=torch.float32)
    yt = torch.as_tensor(y, dtype=torch.float32)
    if canonical:
        gt = torch.as_tensor(np.asarray(groups), dtype=torch.long)
        gain_t = torch.as_tensor(affines[0], dtype=torch.float32)
        offset_t = torch.as_tensor(affines[1], dtype=torch.float32)
        noise_t = torch.as_tensor(config.offset_noise * np.asarray(affines[1]).std(axis=0), dtype=torch.float32)
    n = len(zt)
    steps_per_epoch = max(n // config.batch, 1)
    opt = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, config.learning_rate, total_steps=config.epochs * steps_per_epoch)
    gen = torch.Generator().manual_seed(seed)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.epochs * steps_per_epoch, desc="training layout glove model", unit="batch", leave=False)
    for _ in range(config.epochs):
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for i in range(steps_per_epoch):  # mini-batches
            idx = perm[i * config.batch : (i + 1) * config.batch]
            zb, yb = zt[idx], yt[idx]
            canon = torch.zeros(len(idx), dtype=torch.bool)
            if canonical:
                canon = torch.rand(len(idx), generator=gen) < config.canonical_share
                g = gt[idx]
                jitter = noise_t * torch.randn(zb.shape, generator=gen)
                zb = torch.where(canon[:, None], gain_t[g] * zb + offset_t[g] + jitter, zb)
            mb = torch.ones_like(zb)
            rows = torch.nonzero(torch.rand(len(zb), generator=gen) < config.mask_share)[:, 0]
            for _k in range(2):  # mask up to two sensors per chosen row
                mb[rows, torch.randint(0, s, (len(rows),), generator=gen)] = 0.0
            out = net(zb, mb)
            mean = torch.where(canon[:, None], out[:, 2 * d : 3 * d], out[:, :d])
            logvar = torch.where(canon[:, None], out[:, 3 * d :], out[:, d : 2 * d])
            mse = ((mean - yb) ** 2).mean()
            nll = 0.5 * (logvar + (mean.detach() - yb) ** 2 * torch.exp(-logvar)).mean()
            opt.zero_grad()
            (mse + config.nll_weight * nll).backward()
            opt.step()
            sched.step()
            total += float(mse.detach())
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.set_postfix(rmse_deg=f"{math.degrees(math.sqrt(total / steps_per_epoch)):.2f}")
    if bar is not None:
        bar.close()
    p = {k: v.detach().numpy().astype(np.float64) for k, v in net.state_dict().items() if k not in ("nbr", "adj")}
    heads_w, heads_b = p["heads.weight"].T, p["heads.bias"]
    part = {
        name: (heads_w[:, k * d : (k + 1) * d], heads_b[k * d : (k + 1) * d])
        for k, name in enumerate(("head", "logvar", "calib", "calib_logvar"))
    }
    if not canonical:
        part["calib"], part["calib_logvar"] = part["head"], part["logvar"]
    return _finish(
        LayoutGloveModel,
        common,
        z,
        np.ones(z.shape, bool),
        y,
        head_weight=part["head"][0],
        head_bias=part["head"][1],
        logvar_weight=part["logvar"][0],
        logvar_bias=part["logvar"][1],
        calib_weight=part["calib"][0],
        calib_bias=part["calib"][1],
        calib_logvar_weight=part["calib_logvar"][0],
        calib_logvar_bias=part["calib_logvar"][1],
        neighbours=nbr,
        adjacency=adj,
        w1=p["w1"],
        b1=p["b1"],
        u2=p["u2.weight"],
        u2_bias=p["u2.bias"],
        v2=p["v2.weight"],
        b2=p["b2"],
        fc=p["fc.weight"],
        fc_bias=p["fc.bias"],
    )


@dataclass(frozen=True)
class TrainingRun:
    """What :func:`train_default_models` made: both models, the data size and the time it took."""

    layout: LayoutGloveModel
    ridge: RidgeGloveModel
    n_frames: int
    n_wears: int
    seconds: float


def train_default_models(
    users=TRAIN_USERS,
    wears_per_user: int = 4,
    minutes_per_wear: float = 3.0,
    seed: int = 0,
    progress: bool = True,
    config: LayoutConfig = LayoutConfig(),
    glove: GloveSimulator | None = None,
    normalised: bool = False,
) -> TrainingRun:
    """Simulate the multi-user dataset and train the layout network and the ridge baseline on it."""
    start = time.perf_counter()
    glove = GloveSimulator() if glove is None else glove
    users = list(users)
    rng = np.random.default_rng([seed, 0x610FE])
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(users) * wears_per_user, desc="simulating glove wearings", unit="wear", leave=False)
    x, y, groups = simulate_dataset(
        users, wears_per_user, minutes_per_wear, rng, glove=glove, progress=bar.update if bar else None
    )
    if bar is not None:
        bar.close()
    info = {
        "users": [int(min(users)), int(max(users))] if users else [],
        "n_users": len(users),
        "wears_per_user": wears_per_user,
        "minutes_per_wear": minutes_per_wear,
        "frames": int(len(x)),
        "seed": seed,
    }
    run = fit_default_models(x, y, groups, info, glove.layout, seed=seed, progress=progress, config=config, normalised=normalised)
    return replace(run, seconds=time.perf_counter() - start)


def fit_default_models(
    readings,
    angles,
    groups,
    info: dict,
    layout: SensorLayout,
    seed: int = 0,
    progress: bool = True,
    config: LayoutConfig = LayoutConfig(),
    normalised: bool = False,
) -> TrainingRun:
    """The layout network and the ridge baseline on ``readings (N, S)`` pF, ``angles (N, 20)`` rad
    of the wearings ``groups (N,)`` (0 .. G-1); ``info`` describes the data in the models.

    ``normalised``: both read per-wear normalised readings (:func:`wear_normalised_frames`).
    """
    start = time.perf_counter()
    x, y, typical = readings, angles, None
    if normalised:
        x, y, groups, typical, norms = _wear_normalised(readings, angles, groups, NormalisationSettings())
        info = {**info, "wear_normalised": True}
    names = (layout.names, cv.ARTICULATION_NAMES)
    if progress:
        print("fitting the ridge baseline and each wearing's input affine ...", flush=True)
    mean, scale = _standardisation(x)
    gain, offset, _, _ = fit_wear_affines((x - mean) / scale, y, groups)
    ridge = fit_ridge_model(x, y, *names, groups=groups, affines=(gain, offset), info={**info, "model": "ridge"}, seed=seed)
    net = fit_layout_model(
        x,
        y,
        layout.positions,
        *names,
        groups=groups,
        affines=(gain, offset),
        config=config,
        seed=seed,
        progress=progress,
        info={**info, "model": "layout", **vars(config)},
    )
    if typical is not None:
        response = SensorResponse.fit(x, y, norms)
        net = replace(net, wear_normalisation_pf=typical).with_response(response)
        ridge = replace(ridge, wear_normalisation_pf=typical).with_response(response)
    return TrainingRun(net, ridge, len(x), int(np.max(groups)) + 1, time.perf_counter() - start)
