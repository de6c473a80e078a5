"""The model fit's values: its settings (:class:`FitConfig`), the observed hand it fits
(:class:`ObservedHand`), one frame's result (:class:`ModelFit`) and the mirror images that fit a
left hand as a right one (:func:`mirror_model`, :func:`mirror_dofs`)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ... import conventions as cv
from ...hand.model import HandModel


@dataclass(frozen=True)
class FitConfig:
    """Sizes and weights of the fit; every residual is in mm (the silhouette's pixels at their depth).

    ``iterations`` Levenberg–Marquardt steps (starting ``damping``, each step at most
    ``max_step_rad`` per angle and ``max_step_mm`` of translation); at most ``max_points`` observed
    hand points within ``gate_mm`` of the start's surface, inside the cube of ``crop_half_mm``
    about its palm, and ``silhouette_samples`` silhouette pixels; Huber threshold ``huber_mm``; the
    silhouette term's weight, and the share of a sphere's radius its centre may lie outside
    (``silhouette_slack``: edge dropout at fingertips), the depth conflict's tolerance
    ``front_tolerance_mm``; the temporal prior per radian and per mm of the previous fit's DOFs;
    the network-joint prior's weight (times ``0.25 + confidence``).

    While tracking, where the previous fit's joints (posed on this frame's model) lie within
    ``agree_mm`` of the network's on average, the fit takes at most ``agreed_max_points`` points,
    and with ``warm_start`` it starts from the previous fit's DOFs instead of the network's joints,
    running ``warm_iterations`` steps with the early stop ``warm_min_decrease``.
    """

    iterations: int = 5
    #: Stop after an accepted step that lowered the energy by less than this share of it (0: run
    #: every iteration; measured in the README, where early stops cost accuracy on real frames).
    min_decrease: float = 0.0
    max_points: int = 448
    agree_mm: float = 10.0
    agreed_max_points: int = 448
    warm_start: bool = False
    warm_iterations: int = 3
    warm_min_decrease: float = 0.0
    silhouette_samples: int = 512
    gate_mm: float = 30.0
    crop_half_mm: float = 125.0
    huber_mm: float = 5.0
    silhouette_weight: float = 0.7
    silhouette_slack: float = 0.25
    front_tolerance_mm: float = 8.0
    temporal_mm_per_rad: float = 15.0
    temporal_mm_per_mm: float = 0.1
    joint_prior_weight: float = 0.15
    damping: float = 1e-2
    max_step_rad: float = 0.3
    max_step_mm: float = 15.0
    #: The joint confidence factor (:meth:`ModelFit.confidence_factor`): 1 up to ``*_free_mm`` of
    #: local error and of the move from the network's joint, then falling with ``*_scale_mm``.
    confidence_free_mm: float = 4.0
    confidence_scale_mm: float = 8.0
    moved_free_mm: float = 5.0
    moved_scale_mm: float = 10.0


@dataclass(frozen=True)
class ModelFit:
    """One frame's fit.

    Attributes:
        dofs: ``(N_DOF,)`` mm and rad, the fitted pose of ``model``.
        joints: ``(21, 3)`` mm, its H_D joints (camera frame).
        centres: ``(n, 3)`` mm, its sphere centres.
        model: the fitted :class:`~handfusion.hand.model.HandModel`.
        e3d_mm: mean distance of the observed hand points to the fitted surface (NaN without points).
        e2d_px: mean image distance of the model's samples outside the observed silhouette.
        e3d_start_mm, e2d_start_px: the same for the start (the network's joints).
        joint_error_mm: ``(21,)`` per joint, the mean data-to-model distance of the points nearest
            the blocks the joint's sphere belongs to, plus its sample's distance outside the
            silhouette (mm at its depth); NaN where neither speaks.
        n_points: observed hand points used.
        start_joints: ``(21, 3)`` mm, the joints the fit started from (the network's).
        timings: milliseconds of observing the hand (``observe``) and of the iterations (``fit``).
        agreed: the network's joints agreed with the previous fit's (:attr:`FitConfig.agree_mm`).
        warm: the fit started from the previous fit (:attr:`FitConfig.warm_start`; then
            ``e3d_start_mm`` and ``e2d_start_px`` are the previous fit's on this frame, not the
            network joints').
        iterations: the steps tried (accepted or not).
    """

    dofs: np.ndarray
    joints: np.ndarray
    centres: np.ndarray
    model: HandModel
    e3d_mm: float
    e2d_px: float
    e3d_start_mm: float
    e2d_start_px: float
    joint_error_mm: np.ndarray
    n_points: int
    start_joints: np.ndarray
    timings: dict = field(default_factory=dict)
    agreed: bool = False
    warm: bool = False
    iterations: int = 0

    def confidence_factor(self, config: FitConfig = FitConfig()) -> np.ndarray:
        """``(21,)`` in (0, 1], the product of two falls ``1 / (1 + (max(x - free, 0) / scale)^2)``:
        of the joint's local error (:attr:`joint_error_mm`; none where nothing was measured) and
        of how far the fit moved it from the network's joint (a joint the data moved far from
        where the network put it is one of the two wrong)."""

        def fall(x, free, scale):
            return 1.0 / (1.0 + (np.maximum(x - free, 0.0) / scale) ** 2)

        moved = np.linalg.norm(self.joints - self.start_joints, axis=1)
        local = np.nan_to_num(self.joint_error_mm, nan=0.0)
        return fall(local, config.confidence_free_mm, config.confidence_scale_mm) * fall(
            moved, config.moved_free_mm, config.moved_scale_mm
        )

    def mirrored(self, model: HandModel | None = None) -> ModelFit:
        """This fit mirrored in the camera's x (``x -> -x``): the other side's hand (``model``, by
        default :func:`mirror_model` of this one's) in the same pose, its figures unchanged."""
        model = mirror_model(self.model) if model is None else model
        return replace(
            self,
            dofs=mirror_dofs(self.dofs),
            joints=self.joints * _FLIP,
            centres=self.centres * _FLIP,
            model=model,
            start_joints=self.start_joints * _FLIP,
        )


_FLIP = np.array([-1.0, 1.0, 1.0])
_MIRROR = np.diag(_FLIP)


def mirror_model(model: HandModel) -> HandModel:
    """The same hand of the other side: the mirror image in the hand frame's x (as
    :func:`~handfusion.hand.model.default_hand` builds a left hand from the right), with the DOF
    signs of abduction, twist and wrist abduction turned so that one DOF vector is one pose."""
    signs = np.array(model.dof_signs)
    signs[cv.ABDUCTION] *= -1.0
    signs[cv.TWIST] *= -1.0
    signs[cv.DOF_INDEX["wrist_abduction"]] *= -1.0
    return HandModel(
        "left" if model.side == "right" else "right",
        model.rest_centres @ _MIRROR,
        model.radii,
        model.blocks,
        _MIRROR @ model.rest_rotations @ _MIRROR,
        model.rest_translations @ _MIRROR,
        model.centre_phalange,
        signs,
        model.centre_names,
    )


def mirror_dofs(dofs) -> np.ndarray:
    """``(..., N_DOF)`` the DOFs that pose :func:`mirror_model` as ``dofs`` pose the model, mirrored in
    the camera's x: the global translation's x and the rotation vector's y and z turn."""
    out = np.array(dofs, float)
    out[..., cv.GLOBAL_TRANSLATION] *= _FLIP
    out[..., cv.GLOBAL_ROTATION] *= -_FLIP
    return out


@dataclass(frozen=True)
class ObservedHand:
    """The observed hand near a start pose: ``points (P, 3)`` mm (at most ``max_points``), the
    silhouette ``mask (h, w)`` of the window whose top-left pixel is ``origin (u0, v0)``, the
    observed depth ``window_mm (h, w)`` and ``silhouette_px (Q, 2)`` sampled silhouette pixels."""

    points: np.ndarray
    mask: np.ndarray
    window_mm: np.ndarray
    origin: tuple
    silhouette_px: np.ndarray
