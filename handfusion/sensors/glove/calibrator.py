"""Self-calibration of a glove model from depth-camera labels, for this user and this wearing.

While the camera sees the hand confidently, each depth frame gives a pair (glove readings,
angles measured from the depth estimate).  :class:`GloveCalibrator` collects them and refines
the mapping of a :class:`~.model.GloveModel`:

* an **input affine** per sensor, ``z -> gain * z + offset`` on the standardised readings (this
  wearing's gain and offset of every sensor), fitted by damped Gauss-Newton through the model's
  **calibration head** (trained on readings normalised per wearing, see
  :class:`~.model.GloveModel`) with a Gaussian prior at the identity;
* optionally that **linear head** refitted by weighted ridge regression with the model's
  calibration head as the prior mean.

Both are exponentially weighted least squares over a buffer of recent labelled frames: the
batch form of recursive least squares with a forgetting factor.  Labels below a confidence
threshold are ignored and outliers (residual beyond ``k`` robust standard deviations, from the
median absolute deviation) rejected.  One labelled block in five goes to a **held-out buffer**
instead; a refit is adopted only if it does not raise the held-out error of the mapping in use,
so calibration never makes the glove worse on recent labelled frames.

The predicted error of a calibrated mapping is the calibration variance head's, scaled to the
held-out improvement, plus the error the sensors' drift would cause from here on
(:attr:`CalibrationSettings.drift_share`).

Generic in the number of sensors ``S`` and outputs ``D``; thresholds and priors are in the
outputs' unit (rad for the reference glove).  Streaming-friendly: call
:meth:`GloveCalibrator.update` with small batches (e.g. every depth frame at 30 Hz); it refits
every :attr:`CalibrationSettings.refit_every` accepted frames.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np

from ...errors import CalibrationError
from .calibration_settings import CalibrationReport, CalibrationSettings
from .model import GloveEstimate, GloveModel, GloveModelError, SensorCheck

CALIBRATION_FORMAT = "handfusion.glove_calibration"
CALIBRATION_VERSION = 1
_MAD_TO_SD = 1.4826

#: A Gauss-Newton step that lowers the objective by more than this share takes a new Jacobian for the
#: next one.  On the tracker benchmark's session the first refit (from the identity) drops 35 % in
#: its first step and takes two Jacobians; the warm-started ones drop 2-4 % and take one.  The four
#: refits took 47 % of the time of a Jacobian per step and ended within 0.3 % of its objective.
_JACOBIAN_REFRESH_DROP = 0.1


@dataclass(frozen=True, eq=False)
class _Mapping:
    """A calibrated mapping: input affine ``(S,)`` and head ``(F, D)``, ``(D,)``, error scale ``(D,)``."""

    gain: np.ndarray
    offset: np.ndarray
    curvature: np.ndarray
    head_weight: np.ndarray
    head_bias: np.ndarray
    sigma_scale: np.ndarray
    extra_var: np.ndarray | None = None  # (D,) rad^2 added to the predicted variance
    calibrated: bool = False  # whether the head is (refitted from) the model's calibration head

    @classmethod
    def base(cls, model: GloveModel) -> _Mapping:
        s, d = model.n_sensors, model.n_outputs
        return cls(
            np.ones(s), np.zeros(s), np.zeros(s), np.array(model.head_weight, float), np.array(model.head_bias, float), np.ones(d)
        )

    @classmethod
    def calibration_base(cls, model: GloveModel) -> _Mapping:
        """Identity input transform with the model's calibration head."""
        return replace(
            cls.base(model),
            head_weight=np.array(model.calib_weight, float),
            head_bias=np.array(model.calib_bias, float),
            calibrated=True,
        )

    def transform(self, z) -> np.ndarray:
        """Standardised readings as the base model expects them: ``gain z + offset + curvature z^2``."""
        return self.gain * z + self.offset + self.curvature * z * z


class _Buffer:
    """Labelled frames: standardised readings, usable flags, labels, weights and arrival index."""

    def __init__(self, s: int, d: int, capacity: int):
        self.capacity = capacity
        self.z = np.zeros((0, s))
        self.ok = np.zeros((0, s), bool)
        self.y = np.zeros((0, d))
        self.w = np.zeros((0, d))
        self.index = np.zeros(0, np.int64)

    def __len__(self) -> int:
        return len(self.z)

    def add(self, z, ok, y, w, index) -> None:
        keep = slice(max(0, len(self.z) + len(z) - self.capacity), None)
        self.z = np.concatenate([self.z, z])[keep]
        self.ok = np.concatenate([self.ok, ok])[keep]
        self.y = np.concatenate([self.y, y])[keep]
        self.w = np.concatenate([self.w, w])[keep]
        self.index = np.concatenate([self.index, index])[keep]


class GloveCalibrator:
    """A glove model calibrated online for one user and one wearing.

    ``update(readings (n, S) pF, angles (n, D) rad, confidence (n, D) or None)`` learns from
    labelled frames and returns a :class:`CalibrationReport`; ``predict(readings)`` gives a
    :class:`~.model.GloveEstimate` with the current mapping.  ``save`` / ``load`` keep a user's
    calibration in a JSON file.
    """

    def __init__(self, model: GloveModel | None = None, settings: CalibrationSettings = CalibrationSettings()):
        self.model = GloveModel.default() if model is None else model
        if not isinstance(self.model, GloveModel):
            raise TypeError(f"GloveCalibrator needs a GloveModel, got {type(self.model).__name__}")
        if self.model.wear_normalised:
            raise GloveModelError(
                "the calibrator reads raw pF; for a per-wear normalised model give it model.for_wear(normalisation)"
            )
        self.settings = settings
        s, d = self.model.n_sensors, self.model.n_outputs
        self._mapping = _Mapping.base(self.model)
        self._train = _Buffer(s, d, settings.buffer_frames)
        self._heldout = _Buffer(s, d, settings.heldout_frames)
        self._seen = 0  # frames given so far (blocks are counted on it)
        self._since_refit = 0
        self._coverage = np.zeros((d, settings.coverage_bins), np.int64)
        self._scale: np.ndarray | None = None  # robust residual sd per output (rad)
        self.adopted = 0  # refits adopted so far
        self._heldout_seen = None  # ((mapping, held-out readings, scale), error): the last _heldout_error

    # ------------------------------------------------------------------ state

    @property
    def gain(self) -> np.ndarray:
        """``(S,)`` the input gain on standardised readings (1 uncalibrated)."""
        return self._mapping.gain.copy()

    @property
    def offset(self) -> np.ndarray:
        """``(S,)`` the input offset on standardised readings (0 uncalibrated)."""
        return self._mapping.offset.copy()

    @property
    def calibrated(self) -> bool:
        return self.adopted > 0

    def coverage(self) -> np.ndarray:
        """``(D,)`` in [0, 1]: the share of each output's typical range seen in accepted labels."""
        return (self._coverage >= self.settings.coverage_min).mean(axis=1)

    def reset(self) -> None:
        """Forget this wearing: back to the base model, buffers emptied."""
        self.__init__(self.model, self.settings)

    def new_wear(self) -> None:
        """The glove was put on again: the labelled frames of the wear before are dropped, the mapping
        in use is kept (where the new wear's refits start from, and what the guard must beat) and a
        refit is due as soon as the new wear has labels enough."""
        s, d = self.model.n_sensors, self.model.n_outputs
        self._train = _Buffer(s, d, self.settings.buffer_frames)
        self._heldout = _Buffer(s, d, self.settings.heldout_frames)
        self._since_refit = self.settings.refit_every
        self._heldout_seen = None

    # ------------------------------------------------------------------ prediction

    def predict(self, readings) -> GloveEstimate:
        """Angles ``(n, D)`` rad and confidence with the current mapping for ``readings (n, S)`` pF."""
        z, check = self.model.standardise(readings)
        return self._estimate(self._mapping, z, check)

    def _estimate(self, m: _Mapping, z, check: SensorCheck) -> GloveEstimate:
        return self.model.estimate(m.transform(z), check, m.head_weight, m.head_bias, m.sigma_scale, m.calibrated, m.extra_var)

    def _angles(self, m: _Mapping, z, ok) -> np.ndarray:
        return self.model.features(m.transform(z), ok) @ m.head_weight + m.head_bias

    # ------------------------------------------------------------------ learning

    def update(self, readings, angles, confidence=None, refit: bool | None = None) -> CalibrationReport:
        """Learn from labelled frames: ``readings (n, S)`` pF, ``angles (n, D)`` rad, ``confidence (n, D)``.

        ``confidence`` None means 1 for every label; NaN labels count as confidence 0.
        ``refit`` True forces a refit now, False defers it, None refits every ``refit_every``
        accepted frames.
        """
        cfg, model = self.settings, self.model
        z, check = model.standardise(readings)
        y = np.array(angles, float)
        n, d = len(z), model.n_outputs
        if y.ndim == 1 and n == 1:
            y = y[None]
        if y.shape != (n, d):
            raise CalibrationError(f"angles must be ({n}, {d}) rad for {n} frames of readings, got {np.shape(angles)}")
        conf = np.ones((n, d)) if confidence is None else np.array(confidence, float)
        if conf.ndim == 1 and n == 1:
            conf = conf[None]
        if conf.shape != (n, d):
            raise CalibrationError(f"confidence must be ({n}, {d}), got {np.shape(confidence)}")
        conf = np.where(np.isfinite(conf) & np.isfinite(y), np.clip(conf, 0.0, 1.0), 0.0)
        y = np.where(np.isfinite(y), y, 0.0)
        # Confidence, then outliers against the current mapping.
        usable = conf >= cfg.min_confidence
        low = ~usable.any(axis=1)
        w = np.where(usable, conf, 0.0)
        outlier = np.zeros((n, d), bool)
        if n:
            resid = y - self._angles(self._mapping, z, check.ok)
            scale = self._robust_scale(resid, usable)
            outlier = usable & (np.abs(resid) > self._outlier_bound(scale))
            frame_out = outlier.sum(axis=1) > cfg.outlier_frame_share * np.maximum(usable.sum(axis=1), 1)
            outlier |= frame_out[:, None] & usable
            w = np.where(outlier, 0.0, w)
        accepted = w.sum(axis=1) > 0
        index = self._seen + np.arange(n)
        held = ((index // cfg.block_frames) % cfg.heldout_every) == cfg.heldout_every // 2
        for buf, sel in ((self._train, accepted & ~held), (self._heldout, accepted & held)):
            if sel.any():
                buf.add(z[sel], check.ok[sel], y[sel], w[sel], index[sel])
        self._count_coverage(y[accepted], w[accepted] > 0)
        self._seen += n
        self._since_refit += int(accepted.sum())
        before = self._heldout_error(self._mapping)
        refitted, adopted, candidates = False, None, {}
        due = self._since_refit >= cfg.refit_every if refit is None else bool(refit)
        if due and self._buffers_ready():
            refitted = True
            adopted, candidates = self._refit(before)
            self._since_refit = 0
        return CalibrationReport(
            frames=n,
            accepted=int(accepted.sum()),
            heldout=int((accepted & held).sum()),
            low_confidence=int(low.sum()),
            outliers=int((outlier.any(axis=1) & ~low).sum()),
            train_frames=len(self._train),
            heldout_frames=len(self._heldout),
            refitted=refitted,
            adopted=adopted,
            heldout_error=self._heldout_error(self._mapping) if adopted else before,
            heldout_error_before=before,
            candidate_errors=candidates,
            coverage=self.coverage(),
            bad_sensors=check.bad_sensors,
        )

    @property
    def refit_due(self) -> bool:
        """Whether enough frames were accepted since the last refit, and the buffers hold enough, for the next."""
        return self._since_refit >= self.settings.refit_every and self._buffers_ready()

    def _buffers_ready(self) -> bool:
        """Whether the buffers hold enough frames to fit on and to check the fit against."""
        return len(self._train) >= self.settings.min_frames and len(self._heldout) >= self.settings.min_heldout

    def refit_later(self) -> GloveCalibrator:
        """A refit on the frames buffered now, to run elsewhere (another thread or process): a copy
        of this calibrator's state that :func:`run_refit` refits; :meth:`adopt` puts what it returns
        in use here.  Meanwhile, updates and predictions go on with the mapping in use now."""
        shadow = copy.copy(self)
        shadow._train, shadow._heldout = copy.copy(self._train), copy.copy(self._heldout)  # add() replaces their arrays
        self._since_refit = 0
        return shadow

    def adopt(self, refit: Refit) -> str | None:
        """Put a :func:`run_refit` result in use (if its guard took it); returns the candidate taken, or None."""
        if refit.adopted is not None:
            self._mapping, self._scale = refit.mapping, refit.scale
            self.adopted += 1
        return refit.adopted

    def refit(self) -> CalibrationReport:
        """Refit now on the buffered frames (no new frames)."""
        s = self.model.n_sensors
        return self.update(np.zeros((0, s)), np.zeros((0, self.model.n_outputs)), refit=True)

    def _robust_scale(self, resid, usable) -> np.ndarray:
        """``(D,)`` rad: robust sd of the residuals, from the last refit or from this batch."""
        if self._scale is not None:
            return self._scale
        scale = np.full(resid.shape[1], np.radians(10.0))
        for j in range(resid.shape[1]):  # outputs, not frames
            r = resid[usable[:, j], j]
            if len(r) >= 10:
                scale[j] = max(_MAD_TO_SD * np.median(np.abs(r - np.median(r))), np.radians(1.0))
        return scale

    def _outlier_bound(self, scale) -> np.ndarray:
        """``(D,)`` rad: residuals beyond this are outliers (never below ``min_outlier_rad``)."""
        scale = np.radians(10.0) if scale is None else scale
        return np.maximum(self.settings.outlier_k * scale, self.settings.min_outlier_rad)

    def _count_coverage(self, y, used) -> None:
        lo, hi = self.model.output_range[:, 0], self.model.output_range[:, 1]
        bins = self.settings.coverage_bins
        b = np.clip(((y - lo) / np.maximum(hi - lo, 1e-9) * bins).astype(int), 0, bins - 1)
        for j in range(y.shape[1]):  # outputs, not frames
            self._coverage[j] += np.bincount(b[used[:, j], j], minlength=bins)

    def _weights(self, buf: _Buffer) -> np.ndarray:
        """``(n, D)`` label weights times the forgetting factor by age."""
        age = (self._seen - 1 - buf.index).astype(float)
        return buf.w * (self.settings.forgetting**age)[:, None]

    def _heldout_error(self, m: _Mapping) -> float:
        """Robust mean absolute held-out error (rad): residuals clipped at the outlier bound."""
        buf = self._heldout
        if len(buf) == 0:
            return float("nan")
        # Asked at every update, while the held-out frames change at one in five (their arrays are
        # replaced, never changed in place) and the mapping and scale at a refit.
        key = (m, buf.z, self._scale)
        if self._heldout_seen is not None and all(a is b for a, b in zip(self._heldout_seen[0], key)):
            return self._heldout_seen[1]
        resid = np.abs(self._angles(m, buf.z, buf.ok) - buf.y)
        bound = self._outlier_bound(self._scale)
        w = buf.w
        per_output = (np.minimum(resid, bound) * w).sum(axis=0) / np.maximum(w.sum(axis=0), 1e-12)
        error = float(per_output[w.sum(axis=0) > 0].mean()) if (w.sum(axis=0) > 0).any() else float("nan")
        self._heldout_seen = (key, error)
        return error

    # ------------------------------------------------------------------ the refit

    def _refit(self, current_error: float) -> tuple[str | None, dict]:
        cfg, model = self.settings, self.model
        base = _Mapping.calibration_base(model)
        buf = self._train
        w_all = self._weights(buf)
        fit = self._fit_rows(len(buf))
        z, ok, y, w = buf.z[fit], buf.ok[fit], buf.y[fit], w_all[fit]
        affine = self._fit_affine(z, ok, y, w, base)
        candidates = {"affine": affine}
        if cfg.refit_head:
            feats = model.features(affine.transform(buf.z), buf.ok)
            weight, bias = self._fit_head(feats, buf.y, w_all, affine)
            candidates["affine+head"] = replace(affine, head_weight=weight, head_bias=bias)
        errors = {name: self._heldout_error(m) for name, m in candidates.items()}
        best = min(errors, key=errors.get)
        if not (errors[best] <= current_error or not math.isfinite(current_error)):
            return None, errors
        chosen = candidates[best]
        scale = self._sigma_scale(chosen)
        self._mapping = replace(chosen, sigma_scale=scale, extra_var=self._drift_var(chosen))
        self._scale = self._residual_scale(self._mapping)
        self.adopted += 1
        return best, errors

    def _fit_rows(self, n: int) -> np.ndarray:
        """Rows for the affine fit: all if few, else the newest half and a spread of the rest."""
        m = self.settings.max_fit_frames
        if n <= m:
            return np.arange(n)
        recent = np.arange(n - m // 2, n)
        older = np.linspace(0, n - m // 2 - 1, m - m // 2).astype(int)
        return np.concatenate([older, recent])

    def _huber(self, resid, w) -> np.ndarray:
        scale = self._scale if self._scale is not None else self._robust_scale(resid, w > 0)
        c = np.maximum(self.settings.huber_k * scale, self.settings.min_huber_rad)
        a = np.abs(resid)
        return w * np.where(a > c, c / np.maximum(a, 1e-12), 1.0)

    def _fit_affine(self, z, ok, y, w, m: _Mapping) -> _Mapping:
        """Damped Gauss-Newton for the input transform, prior at the identity, head held at ``m``'s.

        Parameters per sensor: gain and offset, and the curvature if the settings ask for it.
        """
        s = self.model.n_sensors
        k = 3 if self.settings.curvature else 2
        lam = np.full(k * s, float(self.settings.affine_prior))
        sd = np.asarray(self.model.offset_sd, float)
        if self.settings.spread_prior and np.all(sd > 0):
            # A sensor whose offset wandered little between training wearings is held closer to 0.
            lam[s : 2 * s] *= (np.median(sd) / sd) ** 2
        cur = self._mapping
        theta = np.concatenate([cur.gain, cur.offset, cur.curvature][:k])  # warm start
        prior = np.concatenate([np.ones(s), np.zeros(s), np.zeros(s)][:k])

        def mapping(t):
            return replace(m, gain=t[:s], offset=t[s : 2 * s], curvature=t[2 * s :] if k == 3 else np.zeros(s))

        def objective(t):
            r = y - (self.model.features(mapping(t).transform(z), ok) @ m.head_weight + m.head_bias)
            return float((self._huber(r, w) * r * r).sum() + (lam * (t - prior) ** 2).sum()), r

        value, resid = objective(theta)
        damping, jz, drop = 1e-3, None, 1.0
        for _ in range(self.settings.gauss_newton_steps):  # iterations, each vectorised over frames
            if drop > _JACOBIAN_REFRESH_DROP:
                # The Jacobian is most of a refit's time (the network backwards per frame and output).
                # It is taken anew only while the fit still moves far: a warm-started refit is near
                # its optimum, where the one of the first step serves the rest (a chord method).
                jz = self.model.output_jacobian(mapping(theta).transform(z), ok, m.head_weight)  # (n, D, S)
            parts = [jz * z[:, None, :], jz, jz * (z * z)[:, None, :]][:k]
            jac = np.concatenate(parts, axis=2)  # (n, D, k S)
            wr = self._huber(resid, w)
            hess = np.einsum("ndp,nd,ndq->pq", jac, wr, jac, optimize=True)
            grad = np.einsum("ndp,nd->p", jac, wr * resid, optimize=True)
            hess[np.diag_indices_from(hess)] += lam
            grad -= lam * (theta - prior)
            diag = np.diag(hess).copy()
            for _try in range(6):  # Levenberg-Marquardt: raise the damping until the step helps
                t_new = theta + np.linalg.solve(hess + damping * np.diag(diag), grad)
                v_new, r_new = objective(t_new)
                if v_new <= value:
                    drop = (value - v_new) / max(value, 1e-300)
                    theta, value, resid = t_new, v_new, r_new
                    damping = max(damping / 10.0, 1e-6)
                    break
                damping *= 10.0
            else:
                break
        return mapping(theta)

    def _fit_head(self, feats, y, w, m: _Mapping) -> tuple[np.ndarray, np.ndarray]:
        """Weighted ridge per output with the base head as the prior mean."""
        lam = self.settings.head_prior
        resid = y - (feats @ m.head_weight + m.head_bias)
        wr = self._huber(resid, w)
        phi = np.concatenate([feats, np.ones((len(feats), 1))], axis=1)
        prior = np.concatenate([m.head_weight, m.head_bias[None]], axis=0)
        out = prior.copy()
        eye = lam * np.eye(phi.shape[1])
        for j in range(y.shape[1]):  # outputs: one small system each
            pw = phi * wr[:, j : j + 1]
            out[:, j] = np.linalg.solve(pw.T @ phi + eye, pw.T @ y[:, j] + lam * prior[:, j])
        return out[:-1], out[-1]

    def _sigma_scale(self, m: _Mapping) -> np.ndarray:
        """``(D,)`` scale on ``m``'s predicted error sd, from the held-out buffer.

        Label noise adds the same to both squared errors, so the fall in held-out squared error
        from the base model to ``m`` is what ``m`` gained: ``m``'s error variance is the base
        model's predicted variance less that gain.  Pooled over outputs (one scale): per output
        the difference is too noisy with depth labels.
        """
        buf = self._heldout
        base = _Mapping.base(self.model)
        w = buf.w
        bound = self._outlier_bound(self._scale)
        e_base = np.minimum(np.abs(self._angles(base, buf.z, buf.ok) - buf.y), bound)
        e_new = np.minimum(np.abs(self._angles(m, buf.z, buf.ok) - buf.y), bound)
        total = max(float(w.sum()), 1e-12)
        gain = float(((e_base**2 - e_new**2) * w).sum()) / total
        check = SensorCheck(np.where(buf.ok, 0, 1).astype(np.int8), self.model.sensor_names)
        var_base = float((self.model.estimate(buf.z, check).sigma ** 2 * w).sum()) / total
        sigma_m = self.model.estimate(m.transform(buf.z), check, m.head_weight, m.head_bias, None, m.calibrated).sigma
        var_m = float((sigma_m**2 * w).sum()) / total
        target = max(var_base - gain, 0.05 * var_base)
        return np.full(self.model.n_outputs, math.sqrt(min(max(target / max(var_m, 1e-12), 0.0025), 100.0)))

    def _drift_var(self, m: _Mapping) -> np.ndarray:
        """``(D,)`` rad^2: the error that drift of the sensors' offsets by ``drift_share`` of their
        spread between wearings would cause, from ``m``'s sensitivity to each sensor."""
        sd = self.settings.drift_share * np.asarray(self.model.offset_sd, float)
        buf = self._heldout
        if not np.any(sd > 0) or len(buf) == 0:
            return np.zeros(self.model.n_outputs)
        rows = np.linspace(0, len(buf) - 1, min(len(buf), 200)).astype(int)
        z = buf.z[rows]
        jac = self.model.output_jacobian(m.transform(z), buf.ok[rows], m.head_weight)  # (n, D, S) per unit z
        slope = m.gain + 2.0 * m.curvature * z  # the transform's own slope per sensor
        return ((jac * slope[:, None, :]) ** 2 * sd**2).sum(axis=2).mean(axis=0)

    def _residual_scale(self, m: _Mapping) -> np.ndarray:
        buf = self._train
        resid = self._angles(m, buf.z, buf.ok) - buf.y
        scale = np.full(resid.shape[1], np.radians(10.0))
        for j in range(resid.shape[1]):  # outputs, not frames
            r = resid[buf.w[:, j] > 0, j]
            if len(r) >= 10:
                scale[j] = max(_MAD_TO_SD * np.median(np.abs(r)), np.radians(1.0))
        return scale

    # ------------------------------------------------------------------ files

    def to_dict(self) -> dict:
        """JSON-able calibration: the mapping, its robust residual scale, coverage and settings."""
        m = self._mapping
        return {
            "format": CALIBRATION_FORMAT,
            "version": CALIBRATION_VERSION,
            "model": model_fingerprint(self.model),
            "n_sensors": self.model.n_sensors,
            "n_outputs": self.model.n_outputs,
            "gain": m.gain.tolist(),
            "offset": m.offset.tolist(),
            "curvature": m.curvature.tolist(),
            "head_weight": m.head_weight.tolist(),
            "head_bias": m.head_bias.tolist(),
            "sigma_scale": m.sigma_scale.tolist(),
            "extra_var": None if m.extra_var is None else m.extra_var.tolist(),
            "calibrated": bool(m.calibrated),
            "residual_scale": None if self._scale is None else self._scale.tolist(),
            "coverage_counts": self._coverage.tolist(),
            "adopted": self.adopted,
            "settings": asdict(self.settings),
        }

    def save(self, path) -> Path:
        """Write this user's calibration to ``path`` (JSON); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict()), encoding="utf-8")
        return path

    @classmethod
    def from_dict(cls, d, model: GloveModel | None = None) -> GloveCalibrator:
        """Inverse of :meth:`to_dict`; raises :class:`CalibrationError` if it does not fit ``model``."""
        model = GloveModel.default() if model is None else model
        if not isinstance(d, dict) or d.get("format") != CALIBRATION_FORMAT:
            raise CalibrationError("not a handfusion glove calibration")
        if d.get("version") != CALIBRATION_VERSION:
            raise CalibrationError(f"unsupported glove calibration version {d.get('version')!r}")
        if d.get("model") != model_fingerprint(model):
            raise CalibrationError(
                f"the calibration was made for another glove model ({d.get('model')!r}, this one is {model_fingerprint(model)!r})"
            )
        try:
            known = {f.name for f in fields(CalibrationSettings)}
            settings = CalibrationSettings(**{k: v for k, v in d["settings"].items() if k in known})
            cal = cls(model, settings)
            s, dd, f = model.n_sensors, model.n_outputs, model.n_features
            arrays = {}
            for name, shape in (
                ("gain", (s,)),
                ("offset", (s,)),
                ("curvature", (s,)),
                ("head_weight", (f, dd)),
                ("head_bias", (dd,)),
                ("sigma_scale", (dd,)),
            ):
                a = np.array(d[name], float)
                if a.shape != shape or not np.all(np.isfinite(a)):
                    raise CalibrationError(f"calibration field {name!r} must be {shape} finite numbers, got shape {a.shape}")
                arrays[name] = a
            counts = np.array(d["coverage_counts"], np.int64)
            if counts.shape != (dd, settings.coverage_bins):
                raise CalibrationError(f"calibration field 'coverage_counts' must be {(dd, settings.coverage_bins)}")
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, CalibrationError):
                raise
            raise CalibrationError(f"incomplete or malformed glove calibration ({type(exc).__name__}: {exc})") from None
        extra = d.get("extra_var")
        extra = None if extra is None else np.array(extra, float)
        if extra is not None and extra.shape != (dd,):
            raise CalibrationError(f"calibration field 'extra_var' must be {(dd,)} numbers")
        cal._mapping = _Mapping(**arrays, extra_var=extra, calibrated=bool(d.get("calibrated", False)))
        cal._scale = None if d.get("residual_scale") is None else np.array(d["residual_scale"], float)
        cal._coverage = counts
        cal.adopted = int(d.get("adopted", 0))
        return cal

    @classmethod
    def load(cls, path, model: GloveModel | None = None) -> GloveCalibrator:
        """Read a calibration written by :meth:`save` for ``model`` (the shipped model by default)."""
        path = Path(path)
        if not path.is_file():
            raise CalibrationError(f"{path}: no such glove calibration file")
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeError, json.JSONDecodeError) as exc:
            raise CalibrationError(f"{path}: not a JSON glove calibration ({exc})") from None
        try:
            return cls.from_dict(d, model)
        except CalibrationError as exc:
            raise CalibrationError(f"{path}: {exc}") from None


@dataclass(frozen=True)
class Refit:
    """What :func:`run_refit` found: the candidate its guard took (None: none beat the mapping in use),
    and the mapping and residual scale to use with it."""

    adopted: str | None
    mapping: _Mapping
    scale: np.ndarray | None


def run_refit(shadow: GloveCalibrator) -> Refit:
    """Refit a :meth:`GloveCalibrator.refit_later` copy (on any thread or process); the original's
    :meth:`~GloveCalibrator.adopt` takes the result."""
    adopted, _ = shadow._refit(shadow._heldout_error(shadow._mapping))
    return Refit(adopted, shadow._mapping, shadow._scale)


def model_fingerprint(model: GloveModel) -> str:
    """A short hash naming a glove model (its kind, sensors, outputs and head)."""
    h = hashlib.sha256()
    h.update(json.dumps([model.kind, list(model.sensor_names), list(model.output_names)]).encode())
    h.update(np.ascontiguousarray(model.head_weight, float).tobytes())
    h.update(np.ascontiguousarray(model.input_mean, float).tobytes())
    return f"{model.kind}-{h.hexdigest()[:16]}"


__all__ = [
    "CALIBRATION_FORMAT",
    "CalibrationError",
    "CalibrationReport",
    "CalibrationSettings",
    "GloveCalibrator",
    "GloveModelError",
    "Refit",
    "model_fingerprint",
    "run_refit",
]
