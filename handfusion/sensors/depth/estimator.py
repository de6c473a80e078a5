"""``DepthPoseEstimator``: 21 H_D joints (mm, camera frame) and a confidence per joint from one depth frame.

Pipeline: localise (the previous pose's palm centre while tracking; else an external prior's, a
:class:`~.crop.CropPrior` such as the IMU arm chain's predicted wrist; else the hand-like blobs of
:func:`~.crop.locate_hands`, a few tried in their order until the network is confident;
:attr:`DepthPose.crop_source` says which), crop the 250 mm cube (:func:`~.crop.crop_hand`), run
the network, vote and mean-shift (:mod:`.voting`), correct the voted joints (:mod:`.refine`); without a prior
a second pass re-crops about the palm centre of the first pass's joints (kept unless it loses a
hand the first pass was confident of).  The confidence is a
logistic function of vote statistics (weight at the mode, share of the weight within the
bandwidth, spread, heat-map peaks) and of the agreement of each voted joint with the observed
depth at its pixel, calibrated on simulated frames of users seen neither in training nor in the
test (``P(error < 20 mm)`` of the refined joint).  Last (``fit_model``, on by default), the
sphere-mesh hand is fitted to the observed depth from those joints (:mod:`.model_fit`): its
joints are reported, its local errors lower the confidence, its E3D and E2D ride along.

Never raises on bad frames: empty, all-zero, saturated, NaN, wrong shape or dtype frames give
``hand_found=False`` with zero confidence (the tracker keeps running).

This module owns the pipeline and the model it loads; the values it returns live in
:mod:`.pose`, the confidence features in :mod:`.confidence`, the checks of the camera and of a
found hand in :mod:`.plausibility` (their names stay importable from here).
"""

from __future__ import annotations

import time
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from ... import conventions as cv
from ...camera import CameraIntrinsics, intrinsics_from_metadata
from ...errors import ModelFileError
from .confidence import CORRECT_MM, N_FEATURES, _observed_depth, _sigmoid, confidence_features
from .crop import CropConfig, CropPrior, LocaliserConfig, crop_hand, locate_hands, palm_centre_from_joints, settle_near
from .crop import warm_up_localiser as warm_localiser
from .model_fit import FitConfig, fit_hand_model, mirror_model, warm_up_fit
from .plausibility import (
    BORDER_MARGIN,
    MAX_FOV_DEG,
    MAX_SIZE_RATIO,
    MIN_FOV_DEG,
    MIN_SIZE_RATIO,
    camera_problem,
    hand_size_ratio,
    in_view_weights,
)
from .pose import DepthPose, DepthPoseSequence
from .prepare import prepare_frame, prepare_frame_timed
from .refine import PoseRefiner
from .runtime import (
    RUNTIME_FORMAT,
    SHIPPED_MODELS,
    TRAIN_EXTRA_HINT,
    WEIGHTS_FORMAT,
    NetConfig,
    OnnxMaps,
    read_model_file,
    read_runtime_file,
    runtime_path,
)
from .voting import dense_vote, warm_up_voting

#: The weights that ship with the package; beside them the network exported to ONNX and the
#: runtime file (:mod:`.runtime`), which are what tracking loads.
DEFAULT_WEIGHTS = SHIPPED_MODELS["default"]


#: From scratch, a blob whose hand-likeness score is within this of the first confident one's is tried
#: too (a second hand: the network's confidence picks the requested side, docs/localisation.md).
OTHER_HAND_SCORE = 1.0


class DepthPoseEstimator:
    """Dense 3D regression hand pose with a per-joint confidence (see the module docstring)."""

    def __init__(self, payload: dict, source: str = "", onnx=None):
        """``payload``: a weights file's contents (:func:`read_weights`, needs torch) or a runtime
        file's (:func:`~.runtime.read_runtime_file`, torch-free); ``onnx``: the network exported by
        :func:`~.network.export_onnx`, run by ONNX Runtime when it matches the weights.  With a
        weights file the torch model runs where ONNX Runtime cannot (:attr:`backend` says which);
        a runtime file needs the export."""
        if payload.get("format") not in (WEIGHTS_FORMAT, RUNTIME_FORMAT):
            raise ValueError(f"{source or 'weights'}: not a handfusion depth model (format {payload.get('format')!r})")
        self.net_config = NetConfig.from_dict(payload["net"])
        self.crop_config = CropConfig(**payload["crop"])
        self.offset_radius_mm = float(payload["offset_radius_mm"])
        #: The torch network (None when loaded from a runtime file: nothing of torch is loaded then).
        self.model = None
        if "state_dict" in payload:
            from .network import DenseRegressionNet, weights_fingerprint

            self.model = DenseRegressionNet(self.net_config)
            self.model.load_state_dict(payload["state_dict"])
            self.model.eval()
            fingerprint = weights_fingerprint(self.model.state_dict())
        else:
            fingerprint = str(payload.get("fingerprint", ""))
        self._onnx = None
        #: ``"onnxruntime"`` or ``"torch"``: what runs the network; ``backend_note`` says why not ONNX Runtime.
        self.backend, self.backend_note = "torch", "no ONNX export given"
        if onnx is not None and Path(onnx).exists():
            try:
                self._onnx = OnnxMaps(onnx, fingerprint)
                self.backend, self.backend_note = "onnxruntime", ""
            except ImportError:
                self.backend_note = "onnxruntime is not installed"
            except Exception as exc:  # noqa: BLE001 - a stale or damaged export: the torch model still runs
                self.backend_note = str(exc) if isinstance(exc, ValueError) else f"{onnx}: unreadable ({type(exc).__name__})"
        self._inference_model = None
        if self._onnx is None:
            if self.model is None:
                raise ValueError(f"{source or 'the runtime file'}: its network cannot run ({self.backend_note})")
            import torch

            from .network import for_inference

            # The fallback's folded copy, made only when it is what runs; batch-1 convolutions run
            # best on one thread (a second one fights the glove and IMU work for the other core).
            torch.set_num_threads(1)
            self._inference_model = for_inference(self.model)
        self.calibration = payload.get("calibration")
        #: The learnt correction of the voted joints (:mod:`.refine`); None: the votes as they are.
        self.refiner = PoseRefiner.from_dict(payload["refiner"]) if payload.get("refiner") else None
        self.training = payload.get("training") or {}
        self.localiser = LocaliserConfig()
        self.bandwidth_mm = 40.0
        self.n_start = 3  # as accurate as 5 starts (evaluate-depth, previous model: 12.48 against 12.56 mm), 40 % less shifting
        #: Candidate crops (:func:`~.crop.locate_hands`, likeliest first) given a first network pass
        #: from scratch at most; the first confident one is kept (else the most confident).  The
        #: passes stop at the first confident one, so the later ones cost only frames where the
        #: likelier crops were not (a hand behind a few hand-sized closer things).
        self.max_candidates = 6
        self.iterations = 10
        #: Fit the sphere-mesh hand to the observed depth after the network (:mod:`.model_fit`);
        #: its joints then replace the network's and its local errors lower their confidence.
        self.fit_model = True
        self.fit_config = FitConfig()
        #: The user's calibrated hand, of either side (None: the template scaled to the network's bone lengths).
        self.hand_model = None
        cal = self.calibration or {}
        self.found_threshold = float(cal.get("found_threshold", 0.0))
        # While tracking, a frame whose mean confidence falls below this is localised afresh too.
        self.retrack_threshold = max(self.found_threshold, 0.5 * float(cal.get("median_confidence", 0.0)))
        self.source = source
        self._warm_up()

    def _warm_up(self) -> None:
        """A network pass, votes, a localisation, a crop and a model fit on small synthetic input, so that the first
        frame costs what the others do (ONNX Runtime's first run and loading compiled kernels otherwise fall on it)."""
        s = self.net_config.input_size
        self._network(np.ones((s, s), np.float32))
        warm_up_fit(self.fit_config)
        j = cv.N_HD_JOINTS
        warm_up_voting(self.n_start)
        warm_localiser()  # and the crop
        tiny = CameraIntrinsics(2, 2, 2.0, 2.0, 0.5, 0.5)
        _observed_depth(prepare_frame(np.ones((2, 2), np.uint16), tiny, 1.0)[0], tiny, np.ones((j, 3)))  # a uint16 frame's
        if self.refiner is not None:
            from ...hand.model import default_hand

            self.refiner.apply(default_hand().rest_joints + [0.0, 0.0, 400.0], np.zeros((j, N_FEATURES)))

    # ------------------------------------------------------------------ construction

    @classmethod
    def load(cls, path) -> DepthPoseEstimator:
        """Load a model written by ``handfusion train-depth``: ``W.pt`` (its torch weights; needs
        ``handfusion[train]``) or ``W.npz`` / ``W.onnx`` (its runtime file and ONNX export, torch-free);
        the ONNX export beside the file runs when it matches the weights."""
        path = Path(path)
        if path.suffix in (".npz", ".onnx"):
            return cls(read_runtime_file(path), str(runtime_path(path)), onnx=path.with_suffix(".onnx"))
        return cls(read_weights(path), str(path), onnx=path.with_suffix(".onnx"))

    @classmethod
    def default(cls) -> DepthPoseEstimator:
        """The shipped model (loaded once per process)."""
        return _default_estimator()

    # ------------------------------------------------------------------ one pass

    def _network(self, image: np.ndarray):
        if self._onnx is not None:
            out = self._onnx(image[None, None])[0]
        else:
            import torch

            x = torch.from_numpy(image)[None, None].contiguous(memory_format=torch.channels_last)
            with torch.inference_mode():
                out = self._inference_model(x)[-1][0].contiguous().numpy()
        j = cv.N_HD_JOINTS
        s = out.shape[-1]
        return out[:j], out[j : 2 * j], out[2 * j :].reshape(j, 3, s, s)

    def _pass(self, depth_mm, intrinsics, centre, timings):
        t0 = time.perf_counter()
        crop = crop_hand(depth_mm, intrinsics, centre, self.crop_config)
        t1 = time.perf_counter()
        hm2, hm3, vec = self._network(crop.image)
        t2 = time.perf_counter()
        vote = dense_vote(
            hm2, hm3, vec, crop.points, crop.valid, self.offset_radius_mm, self.n_start, self.iterations, self.bandwidth_mm
        )
        joints = vote.joints + crop.centre
        t3 = time.perf_counter()
        for k, dt in (("crop", t1 - t0), ("network", t2 - t1), ("voting", t3 - t2)):
            timings[k] = timings.get(k, 0.0) + 1e3 * dt
        return crop, joints, vote, hm2, hm3, int(crop.valid.sum())

    def confidence_from_features(self, features: np.ndarray) -> np.ndarray:
        """``(21,)`` in [0, 1] from :func:`confidence_features`; the uncalibrated fallback uses the
        vote support alone."""
        cal = self.calibration
        if not cal:
            return np.clip(features[:, 0], 0.0, 1.0)
        x = (features - np.asarray(cal["mean"])) / np.asarray(cal["std"])
        return _sigmoid(x @ np.asarray(cal["coef"]) + float(cal["bias"]))

    # ------------------------------------------------------------------ the API

    def estimate(
        self,
        depth,
        intrinsics: CameraIntrinsics,
        depth_unit_mm: float | None = None,
        previous: DepthPose | None = None,
        *,
        refine: bool = True,
        side: str = "right",
        prior: CropPrior | None = None,
        fit_model: bool | None = None,
        hand_model=None,
        _features: bool = False,
        _prepared: tuple | None = None,
    ):
        """Estimate the hand in ``depth (H, W)``: uint16 counts (or floats) of ``depth_unit_mm`` mm
        (default ``intrinsics.depth_unit_mm``; pass 1.0 for a float frame in mm), 0 = no data.

        ``previous``: the last frame's :class:`DepthPose`; when it found the hand its palm centre
        is the crop centre (tracking), and a poor result falls back to localising afresh.
        ``prior``: an external :class:`~.crop.CropPrior` (the IMU arm chain's predicted wrist and hand
        rotation): the seen surface about its palm is cropped next, and it ranks the blobs (those far
        from it last), so the requested hand is taken when two are in view.  From scratch, the
        hand-like blobs are tried in order (``max_candidates`` at most) until one is confident.
        :attr:`DepthPose.crop_source` says which crop gave the result.
        ``refine``: without a prior, re-crop about the first pass's palm centre (two passes).
        ``side``: the hand in view.  The network knows right hands; a left hand is estimated in the
        mirrored image (``u -> W - 1 - u``, which is ``x -> -x`` in the camera frame) and mirrored back.
        ``fit_model``: fit the sphere-mesh hand to the depth after the network (default
        :attr:`fit_model`); the fit of ``previous`` is its temporal prior; ``hand_model``: the hand
        to fit (the user's calibrated shape; default :attr:`hand_model`, else the template scaled
        to the network's bones), of either side (mirrored as needed).  A left hand is fitted as
        the network estimates it, as the right hand of the mirrored image, and mirrored back.
        A found hand whose bones are far from an adult's (under half or over twice the
        template's: a wrong depth unit or intrinsics) is reported as no hand with that reason.
        Returns a :class:`DepthPose`; never raises for a bad frame (a ``prior`` that is not a
        :class:`~.crop.CropPrior` is a TypeError).
        """
        if prior is not None and not isinstance(prior, CropPrior):
            raise TypeError(f"estimate(prior=...) takes a CropPrior or None, got {type(prior).__name__}")
        if (self.fit_model if fit_model is None else fit_model) and not _features:
            prepared = prepare_frame_timed(depth, intrinsics, depth_unit_mm)  # once for the network and the fit
            kw = {"refine": refine, "side": side, "prior": prior, "fit_model": False, "_prepared": prepared}
            pose = self.estimate(depth, intrinsics, depth_unit_mm, previous, **kw)
            return self._with_fit(pose, prepared[0], intrinsics, previous, side, hand_model)
        if cv.check_side(side) == "left":
            return self._estimate_left(depth, intrinsics, depth_unit_mm, previous, refine, _features, prior, _prepared)
        t_start = time.perf_counter()
        if _prepared is None:
            _prepared = prepare_frame_timed(depth, intrinsics, depth_unit_mm)
        depth_mm, why, prepare_ms = _prepared
        t_start -= 1e-3 * prepare_ms  # the total counts the frame's preparation wherever it was done
        timings: dict = {}
        if depth_mm is None:
            timings["total"] = 1e3 * (time.perf_counter() - t_start)
            return (DepthPose.not_found(why, timings), None) if _features else DepthPose.not_found(why, timings)
        try:
            result = self._estimate_mm(depth_mm, intrinsics, previous, refine, timings, prior)
        except Exception as exc:  # noqa: BLE001 - a bug must not stop the tracker; the reason says what
            result = None
            why = f"estimation failed ({type(exc).__name__}: {exc})"
        else:
            why = "no hand-sized blob in the working range"
        timings["total"] = 1e3 * (time.perf_counter() - t_start)
        if result is None:
            pose = DepthPose.not_found(why, timings)
            return (pose, None) if _features else pose
        pose, features = result
        size = hand_size_ratio(pose.joints) if pose.hand_found else 1.0
        if not (MIN_SIZE_RATIO <= size <= MAX_SIZE_RATIO):
            pose = DepthPose.not_found(
                f"implausible hand size ({size:.2g}x an average adult hand): depth unit or intrinsics?", timings
            )
            return (pose, features) if _features else pose
        confidence = pose.confidence * in_view_weights(pose.joints, intrinsics) if pose.hand_found else pose.confidence
        pose = replace(pose, confidence=confidence, timings=timings)
        return (pose, features) if _features else pose

    def _with_fit(self, pose: DepthPose, depth_mm, intrinsics, previous, side, hand_model=None) -> DepthPose:
        """``pose`` refined by the sphere-mesh fit to ``depth_mm`` (the frame as
        :func:`~.prepare.prepare_frame` gives it; ``pose`` unchanged, without a fit, when none was possible)."""
        if not pose.hand_found:
            return pose
        t0 = time.perf_counter()
        try:
            prior = getattr(previous, "fit", None) if previous is not None and getattr(previous, "hand_found", False) else None
            user = self.hand_model if hand_model is None else hand_model
            # Fitted as the network saw it: a right hand (of the mirrored image for a left one).
            right = None if user is None else user if user.side == "right" else mirror_model(user)
            joints, intr = pose.joints, intrinsics
            if side == "left":
                flip = np.array([-1.0, 1.0, 1.0])
                depth_mm, intr, joints = (
                    depth_mm[:, ::-1],
                    replace(intrinsics, cx=intrinsics.width - 1 - intrinsics.cx),
                    joints * flip,
                )
                prior = None if prior is None else prior.mirrored()
            fit = fit_hand_model(depth_mm, intr, joints, pose.confidence, right, getattr(prior, "dofs", None), self.fit_config)
            if fit is not None and side == "left":
                fit = fit.mirrored(user if user is not None and user.side == "left" else None)
        except Exception:  # noqa: BLE001 - the network's pose still stands
            fit = None
        timings = dict(pose.timings)
        timings["fit"] = 1e3 * (time.perf_counter() - t0)
        timings["total"] = timings.get("total", 0.0) + timings["fit"]
        if fit is None:
            return replace(pose, timings=timings)
        # The network's joints' view weights stay; the fitted joints' own apply too (the fit may
        # carry a joint past the border).
        confidence = pose.confidence * fit.confidence_factor(self.fit_config) * in_view_weights(fit.joints, intrinsics)
        return replace(pose, joints=fit.joints, confidence=confidence, timings=timings, fit=fit, network_joints=pose.joints)

    def _estimate_left(self, depth, intrinsics, depth_unit_mm, previous, refine, features, crop_prior=None, prepared=None):
        flip = np.array([-1.0, 1.0, 1.0])
        mirrored = np.asarray(depth)[..., ::-1] if np.ndim(depth) == 2 else depth
        if prepared is not None and prepared[0] is not None:  # the prepared frame mirrored as the frame is
            prepared = (np.ascontiguousarray(prepared[0][:, ::-1]), *prepared[1:])
        intr = intrinsics
        if isinstance(intrinsics, CameraIntrinsics):
            intr = replace(intrinsics, cx=intrinsics.width - 1 - intrinsics.cx)
        prior = None
        if previous is not None and getattr(previous, "hand_found", False):
            prior = DepthPose(previous.joints * flip, previous.confidence, True, previous.timings, previous.centre * flip)
        mirrored_prior = crop_prior.mirrored() if isinstance(crop_prior, CropPrior) else None
        kw = {"refine": refine, "prior": mirrored_prior, "fit_model": False, "_features": features, "_prepared": prepared}
        out = self.estimate(mirrored, intr, depth_unit_mm, prior, **kw)
        pose, extra = out if features else (out, None)
        pose = replace(
            pose, joints=pose.joints * flip, centre=pose.centre * flip, other_hand_centre=pose.other_hand_centre * flip
        )
        return (pose, extra) if features else pose

    def _estimate_mm(self, depth_mm, intrinsics, previous, refine, timings, prior=None):
        """``(DepthPose with crop_source, features)`` or None: the previous pose's palm, then the
        external prior's, then the blobs (see :meth:`estimate`)."""
        result, source = None, ""

        def poor(r):
            return r is None or not r[0].hand_found or float(np.mean(r[0].confidence)) < self.retrack_threshold

        def better(r, than):
            return r is not None and (than is None or np.mean(r[0].confidence) > np.mean(than[0].confidence))

        if previous is not None and getattr(previous, "hand_found", False) and np.all(np.isfinite(previous.joints)):
            centre = palm_centre_from_joints(previous.joints)
            if centre[2] > 50.0:
                result, source = self._from_centre(depth_mm, intrinsics, centre, timings, passes=1), "previous"
        near = None
        if poor(result) and isinstance(prior, CropPrior):
            near = prior.palm_mm
            t0 = time.perf_counter()
            centre = settle_near(depth_mm, intrinsics, near, prior.radius_mm, self.localiser)
            timings["localise"] = timings.get("localise", 0.0) + 1e3 * (time.perf_counter() - t0)
            if centre is not None:
                fresh = self._from_centre(depth_mm, intrinsics, centre, timings, passes=2 if refine else 1)
                if better(fresh, result):
                    result, source = fresh, "prior"
        other = np.full(3, np.nan)
        if poor(result):
            t0 = time.perf_counter()
            blobs = locate_hands(
                depth_mm, intrinsics, self.localiser, near=near, near_radius_mm=prior.radius_mm if near is not None else 100.0
            )
            timings["localise"] = timings.get("localise", 0.0) + 1e3 * (time.perf_counter() - t0)
            ranked = sorted(((s, c, i) for i, b in enumerate(blobs) for c, s in zip(b.candidates, b.scores)), key=lambda x: -x[0])
            centres = [c for _, c, _ in ranked]
            groups = [(i, s) for s, _, i in ranked][: self.max_candidates]
            fresh, rank = self._first_confident(
                depth_mm, intrinsics, centres[: self.max_candidates], timings, passes=2 if refine else 1, groups=groups
            )
            if better(fresh, result):
                result, source = fresh, "blob" if rank == 0 else f"blob:{_ordinal(rank + 1)}"
            if result is not None and np.all(np.isfinite(result[0].centre)):
                # The other hand: the likeliest blob none of whose ends is this hand.
                palm = result[0].centre
                apart = [b for b in blobs if min(np.linalg.norm(c - palm) for c in b.candidates) >= 150.0]
                if apart:
                    best = max(apart, key=lambda b: max(b.scores))
                    other = best.candidates[int(np.argmax(best.scores))]
        if result is None:
            return None
        return replace(result[0], crop_source=source, other_hand_centre=np.asarray(other, float)), result[1]

    def _first_confident(self, depth_mm, intrinsics, centres, timings, passes: int, groups=None):
        """A first pass about each of ``centres`` in turn until one is confident (``found_threshold``),
        then about the next centre of another blob nearly as hand-like (``groups``: each centre's
        ``(blob index, score)``; a score within ``OTHER_HAND_SCORE`` of the confident one's), the more
        confident kept (else the most confident of all); then ``passes - 1`` passes re-cropped about
        its palm.  ``((DepthPose, features) or None, index of the centre)``.

        The second blob is a second hand as often as not: on simulated pairs the network is more
        confident on the requested side's hand (a right hand, or the left in the mirrored frame)
        than on the other one's mirror image (``docs/localisation.md``)."""
        best, best_k, done = None, -1, None
        for k, c in enumerate(centres):
            if done is not None and (groups[k][0] == done[0] or groups[k][1] < done[1] - OTHER_HAND_SCORE):
                continue  # the confident blob's other end, or a blob much less like a hand
            r = self._one(depth_mm, intrinsics, np.asarray(c, float), timings)
            if r is not None and (best is None or r[1].mean() > best[1].mean()):
                best, best_k = r, k
            if done is not None:
                break  # one other blob tried
            if best is not None and float(best[1].mean()) >= self.found_threshold:
                if groups is None:
                    break
                done = groups[best_k]
        if best is None:
            return None, -1
        return self._finish(depth_mm, intrinsics, best, timings, passes), best_k

    def _one(self, depth_mm, intrinsics, centre, timings):
        """One pass about ``centre``: ``(joints, confidence, features, crop centre)`` or None."""
        if not (np.all(np.isfinite(centre)) and centre[2] > 50.0):
            return None
        try:
            crop, joints, vote, hm2, hm3, n_valid = self._pass(depth_mm, intrinsics, centre, timings)
        except ValueError:
            return None
        if n_valid < 10 or not np.all(np.isfinite(joints)):
            return None
        t0 = time.perf_counter()
        features = confidence_features(vote, hm2, hm3, joints, self.crop_config.half_mm, crop.centre, depth_mm, intrinsics)
        conf = self.confidence_from_features(features)
        t1 = time.perf_counter()
        timings["confidence"] = timings.get("confidence", 0.0) + 1e3 * (t1 - t0)
        if self.refiner is not None:
            # The confidence reads the votes and the depth at the voted joints; it is calibrated
            # on the refined joints' errors, which are what leave here.
            joints = self.refiner.apply(joints, features)
            timings["refine"] = timings.get("refine", 0.0) + 1e3 * (time.perf_counter() - t1)
        return joints, conf, features, crop.centre

    def _from_centre(self, depth_mm, intrinsics, centres, timings, passes: int):
        """A first pass about each of ``centres`` (the one with the most vote weight at its modes
        kept), then ``passes - 1``
        passes re-cropped about the palm centre of the last joints; ``(DepthPose, features)`` or None."""
        centres = [np.asarray(centres, float)] if np.ndim(centres) == 1 else [np.asarray(c, float) for c in centres]
        best = None
        for c in centres:  # keep the crop with the most vote weight at the joints' modes
            r = self._one(depth_mm, intrinsics, c, timings)
            if r is not None and (best is None or r[2][:, 1].mean() > best[2][:, 1].mean()):
                best = r
        if best is None:
            return None
        return self._finish(depth_mm, intrinsics, best, timings, passes)

    def _finish(self, depth_mm, intrinsics, best, timings, passes: int):
        """``passes - 1`` passes re-cropped about the palm of ``best`` (a :meth:`_one` result), each
        replacing the last unless it loses a hand the last was confident of; ``(DepthPose, features)``."""
        for _ in range(passes - 1):
            r = self._one(depth_mm, intrinsics, palm_centre_from_joints(best[0]), timings)
            if r is None or (float(r[1].mean()) < self.found_threshold <= float(best[1].mean())):
                break
            best = r
        joints, conf, features, centre = best
        if float(conf.mean()) < self.found_threshold:
            return DepthPose(
                np.full((cv.N_HD_JOINTS, 3), np.nan), np.zeros(cv.N_HD_JOINTS), False, {}, centre, "no confident hand"
            ), features
        return DepthPose(np.asarray(joints, float), conf, True, {}, centre), features

    def estimate_batch(
        self,
        frames,
        intrinsics: CameraIntrinsics,
        depth_unit_mm: float | None = None,
        tracking: bool = True,
        progress: bool = False,
        side: str = "right",
        fit_model: bool | None = None,
    ) -> DepthPoseSequence:
        """Estimate ``frames (N, H, W)`` in order; with ``tracking`` each frame's prior is the last
        frame's pose; ``fit_model`` as :meth:`estimate` takes it.  Returns a :class:`DepthPoseSequence`."""
        poses, previous = [], None
        items = range(len(frames))
        if progress:
            from tqdm import tqdm

            items = tqdm(items, desc="estimate-depth", unit="frame", leave=False)
        for i in items:
            pose = self.estimate(
                frames[i], intrinsics, depth_unit_mm, previous if tracking else None, side=side, fit_model=fit_model
            )
            poses.append(pose)
            previous = pose
        return DepthPoseSequence.from_poses(poses)

    def estimate_recording(self, recording, tracking: bool = True, progress: bool = False) -> DepthPoseSequence:
        """Estimate every frame of a recording's ``depth`` stream (a path or a loaded Recording)."""
        from ...io.recording.reader import Recording, read_recording

        rec = recording if isinstance(recording, Recording) else read_recording(recording, on_disk=("depth",))
        intr = intrinsics_from_metadata(rec.metadata)
        side = (rec.metadata.get("hand") or {}).get("side", "right")
        return self.estimate_batch(rec["depth"]["depth"], intr, intr.depth_unit_mm, tracking, progress, side=side)


def _ordinal(n: int) -> str:
    return f"{n}{'th' if 10 <= n % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(n % 10, 'th')}"


@lru_cache(maxsize=1)
def read_weights(path) -> dict:
    """A weights file's contents (``FileNotFoundError`` or ``ValueError`` naming the file if it is
    missing, unreadable or not a handfusion depth model)."""
    try:
        import torch
    except ImportError:
        raise ModelFileError(
            f"{path}: a torch weights file needs torch ({TRAIN_EXTRA_HINT}); {runtime_path(path).name} beside it runs without"
        ) from None
    return read_model_file(
        Path(path), lambda p: torch.load(p, map_location="cpu", weights_only=True), "depth model weights file", WEIGHTS_FORMAT
    )


def _default_estimator() -> DepthPoseEstimator:
    shipped = runtime_path(DEFAULT_WEIGHTS)
    if not shipped.exists():
        raise FileNotFoundError(f"{shipped}: the shipped depth model is missing (run handfusion train-depth)")
    return DepthPoseEstimator.load(shipped)


__all__ = [
    "DEFAULT_WEIGHTS",
    "CORRECT_MM",
    "N_FEATURES",
    "OTHER_HAND_SCORE",
    "BORDER_MARGIN",
    "MIN_SIZE_RATIO",
    "MAX_SIZE_RATIO",
    "MIN_FOV_DEG",
    "MAX_FOV_DEG",
    "DepthPose",
    "DepthPoseSequence",
    "DepthPoseEstimator",
    "camera_problem",
    "confidence_features",
    "hand_size_ratio",
    "in_view_weights",
    "read_weights",
]
