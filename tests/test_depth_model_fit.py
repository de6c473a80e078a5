"""The sphere-mesh model fit to observed depth: its distance, its recovery of a known pose, E3D/E2D,
left hands, and its place in the depth estimator."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handfusion import conventions as cv
from handfusion.camera import CameraIntrinsics
from handfusion.hand.kinematics import forward_kinematics
from handfusion.hand.rotations import rotation_x, rotation_z, rotvec_from_matrix
from handfusion.sensors.depth.model_fit import (
    FitConfig,
    _geometry,
    fit_hand_model,
    model_for_joints,
    surface_distance,
    surface_distance_reference,
)
from handfusion.sim.depth import render
from handfusion.sim.motion import GESTURES, PALM_TO_CAMERA
from handfusion.sim.users import User

INTR = CameraIntrinsics.sr300_like()


def _pose(gesture: str, roll: float = 0.3, tilt: float = 0.0, depth_mm: float = 450.0, side: str = "right", user: int = 3):
    """A known pose of a test user's hand in front of the camera: ``(model, dofs, kinematics, depth_mm)``."""
    model = User.from_index(user, side).hand_model()
    dofs = np.zeros(cv.N_DOF)
    dofs[cv.ARTICULATION] = GESTURES[gesture]
    dofs[cv.GLOBAL_ROTATION] = rotvec_from_matrix(rotation_z(roll) @ rotation_x(tilt) @ PALM_TO_CAMERA)
    kin = forward_kinematics(dofs, model)
    dofs[cv.GLOBAL_TRANSLATION] += np.array([0.0, 0.0, depth_mm]) - kin.joints.mean(axis=0)
    kin = forward_kinematics(dofs, model)
    depth = render(kin.centres, model, INTR, (), 200.0).depth_mm.astype(np.float64)
    return model, dofs, kin, depth


def test_distance_of_points_on_spheres_and_capsules_is_exact():
    model, _, kin, _ = _pose("open")
    geo = _geometry(model)
    rng = np.random.default_rng(0)
    c, r = kin.centres, model.radii
    # Points straight out from a fingertip sphere, away from everything else: |p - c| - r.
    tip = cv.HG_INDEX["middle_top"]
    bone = c[tip] - c[cv.HG_INDEX["middle_middle"]]
    out = bone / np.linalg.norm(bone)
    gaps = np.array([0.0, 2.5, 10.0])
    pts = c[tip] + (r[tip] + gaps)[:, None] * out
    d, idx, w, nrm = surface_distance(pts, c, r, geo)
    np.testing.assert_allclose(d, gaps, atol=1e-9)
    np.testing.assert_allclose(nrm, np.broadcast_to(out, (3, 3)), atol=1e-9)
    # Against the hull of the blocks sampled densely as interpolated spheres, outside the hand.
    pts = c[rng.integers(len(c), size=400)] + rng.normal(0.0, 15.0, (400, 3))
    a, ref = surface_distance(pts, c, r, geo), surface_distance_reference(pts, c, r, geo)
    outside = ref > 0.5
    assert outside.sum() > 100
    np.testing.assert_allclose(a[0][outside], ref[outside], atol=0.2)
    # The closest point (weights of the block's centres, normal, distance) gives the point back.
    q = np.einsum("pi,pij->pj", a[2], c[a[1]])
    rad = np.einsum("pi,pi->p", a[2], r[a[1]])
    np.testing.assert_allclose(q + (rad + a[0])[:, None] * a[3], pts, atol=1e-6)


@given(st.floats(-0.8, 0.8), st.floats(-0.5, 0.5), st.sampled_from(["open", "count_2", "relaxed", "ok"]))
def test_e3d_and_e2d_of_the_true_pose_on_a_clean_render_are_zero(roll, tilt, gesture):
    model, dofs, kin, depth = _pose(gesture, roll, tilt)
    fit = fit_hand_model(depth, INTR, kin.joints, model=model)
    assert fit is not None and fit.n_points > 50
    # A clean render of the model is on its surface (the rendered forearm goes on past the model's
    # stub of it; the float32 depth's rounding and the pixel grid stay).
    assert fit.e3d_start_mm < 0.3 and fit.e2d_start_px < 0.5
    # ... and the fit stays there.
    assert fit.e3d_mm < 0.3 and fit.e2d_px < 0.5
    assert np.linalg.norm(fit.joints - kin.joints, axis=1).max() < 2.0


@pytest.mark.parametrize("gesture", ["open", "count_2", "relaxed"])
def test_the_fit_recovers_a_known_pose_from_a_perturbed_start(gesture):
    model, dofs, kin, depth = _pose(gesture)
    rng = np.random.default_rng(len(gesture))
    errors = {4: [], 12: []}
    for _ in range(3):
        start = dofs.copy()
        start[cv.ARTICULATION] += rng.normal(0.0, 0.15, len(cv.ARTICULATION))
        start[cv.GLOBAL_ROTATION] += rng.normal(0.0, 0.05, 3)
        start[cv.GLOBAL_TRANSLATION] += rng.normal(0.0, 5.0, 3)
        start_joints = forward_kinematics(start, model).joints
        for iterations in errors:
            config = replace(FitConfig(), joint_prior_weight=0.05, iterations=iterations)
            fit = fit_hand_model(depth, INTR, start_joints, model=model, config=config)
            before = np.linalg.norm(start_joints - kin.joints, axis=1).mean()
            after = np.linalg.norm(fit.joints - kin.joints, axis=1).mean()
            errors[iterations].append((before, after, fit.e3d_start_mm, fit.e3d_mm))
    # The default few iterations (tracking's budget) go a good part of the way; more go most of it.
    for iterations, share in ((4, 0.8), (12, 0.7)):
        before, after, e3d_before, e3d_after = np.array(errors[iterations]).mean(axis=0)
        assert after < share * before, (iterations, errors[iterations])
        assert e3d_after < share * e3d_before, (iterations, errors[iterations])


def test_the_temporal_prior_holds_the_previous_pose_where_the_data_is_silent():
    model, dofs, kin, depth = _pose("open")
    start = dofs.copy()
    start[cv.ARTICULATION] += 0.2
    start_joints = forward_kinematics(start, model).joints
    free = fit_hand_model(depth, INTR, start_joints, model=model)
    held = fit_hand_model(
        depth, INTR, start_joints, model=model, previous_dofs=start, config=replace(FitConfig(), temporal_mm_per_rad=500.0)
    )
    art = cv.ARTICULATION
    assert np.abs(held.dofs[art] - start[art]).mean() < 0.5 * np.abs(free.dofs[art] - start[art]).mean()


def _tracked_frame(gesture: str = "relaxed", seed: int = 7):
    """A rendered frame, the network's joints about it (a perturbed pose) and a previous fit (the
    true pose moved a little, as between two frames): ``(model, dofs, kin, depth, joints, previous)``."""
    model, dofs, kin, depth = _pose(gesture)
    rng = np.random.default_rng(seed)
    start = dofs.copy()
    start[cv.ARTICULATION] += rng.normal(0.0, 0.1, len(cv.ARTICULATION))
    start[cv.GLOBAL_TRANSLATION] += rng.normal(0.0, 3.0, 3)
    previous = dofs.copy()
    previous[cv.ARTICULATION] += rng.normal(0.0, 0.05, len(cv.ARTICULATION))
    previous[cv.GLOBAL_TRANSLATION] += rng.normal(0.0, 2.0, 3)
    return model, dofs, kin, depth, forward_kinematics(start, model).joints, previous


@pytest.mark.parametrize("gesture", ["open", "relaxed", "count_2"])
def test_a_warm_start_from_the_previous_fit_converges_to_the_cold_start_fit(gesture):
    model, dofs, kin, depth, joints, previous = _tracked_frame(gesture)
    cold = fit_hand_model(depth, INTR, joints, model=model, previous_dofs=previous)
    config = replace(FitConfig(), warm_start=True, warm_iterations=5)
    warm = fit_hand_model(depth, INTR, joints, model=model, previous_dofs=previous, config=config)
    assert warm.warm and not cold.warm and 1 <= warm.iterations <= 5
    # Both near the true pose, and near each other: one minimum found from either start.
    for fit in (cold, warm):
        assert np.linalg.norm(fit.joints - kin.joints, axis=1).mean() < 3.0
    assert np.linalg.norm(warm.joints - cold.joints, axis=1).mean() < 2.0
    assert abs(warm.e3d_mm - cold.e3d_mm) < 0.5


def test_a_previous_fit_the_network_disagrees_with_is_no_warm_start():
    model, dofs, kin, depth, joints, previous = _tracked_frame()
    previous[cv.GLOBAL_TRANSLATION] += [25.0, 0.0, 0.0]  # the network's joints 25 mm away from it
    config = replace(FitConfig(), warm_start=True, agree_mm=10.0)
    fit = fit_hand_model(depth, INTR, joints, model=model, previous_dofs=previous, config=config)
    cold = fit_hand_model(depth, INTR, joints, model=model, previous_dofs=previous)
    assert not fit.warm and fit.iterations == cold.iterations == FitConfig().iterations
    np.testing.assert_array_equal(fit.dofs, cold.dofs)  # the cold start's fit, step for step
    # Agreeing within a wider tolerance, the same previous fit is the start.
    wide = fit_hand_model(depth, INTR, joints, model=model, previous_dofs=previous, config=replace(config, agree_mm=60.0))
    assert wide.warm


def test_a_frame_the_network_agrees_on_with_the_previous_fit_is_fitted_on_fewer_points():
    model, dofs, kin, depth, joints, previous = _tracked_frame("open")
    config = replace(FitConfig(), agree_mm=60.0, agreed_max_points=160)
    full = fit_hand_model(depth, INTR, joints, model=model, previous_dofs=previous)
    fewer = fit_hand_model(depth, INTR, joints, model=model, previous_dofs=previous, config=config)
    assert full.n_points > 300 and not full.agreed
    assert fewer.agreed and not fewer.warm and 100 < fewer.n_points <= 160
    assert np.linalg.norm(fewer.joints - kin.joints, axis=1).mean() < 3.0
    # Without a previous fit (from scratch) nothing agrees: every point.
    scratch = fit_hand_model(depth, INTR, joints, model=model, config=config)
    assert not scratch.agreed and scratch.n_points == full.n_points


@settings(max_examples=12, deadline=None)
@given(
    st.sampled_from([0.0, 0.003, 0.05, 1.0]),
    st.integers(1, 6),
    st.booleans(),
    st.sampled_from([448, 160]),
    st.integers(0, 3),
)
def test_the_fit_never_ends_above_the_energy_of_its_start(min_decrease, iterations, warm, warm_points, seed):
    from handfusion.hand.angles import angles_from_joints
    from handfusion.sensors.depth.fit_energy import residuals, within_limits
    from handfusion.sensors.depth.model_fit import observe_hand, posed_centres

    model, dofs, kin, depth, joints, previous = _tracked_frame("relaxed", seed)
    config = replace(
        FitConfig(),
        iterations=iterations,
        min_decrease=min_decrease,
        warm_start=warm,
        agree_mm=60.0,  # the previous fit the start whenever asked for
        warm_iterations=iterations,
        warm_min_decrease=min_decrease,
        agreed_max_points=warm_points,
    )
    fit = fit_hand_model(depth, INTR, joints, model=model, previous_dofs=previous, config=config)
    assert fit.warm == warm and fit.agreed == (warm or warm_points != config.max_points)
    assert fit.iterations <= iterations
    start = within_limits(previous if warm else angles_from_joints(joints, "fixed", model))
    centres, _ = posed_centres(start, model)
    hand = observe_hand(depth, INTR, centres, model, replace(config, max_points=warm_points))
    assert len(hand.points) == fit.n_points
    start_w = config.joint_prior_weight * 1.25

    def energy(d):
        r, _ = residuals(d, posed_centres(d, model)[0], model, hand, INTR, config, joints, np.full(21, start_w), previous)
        return float(r @ r)

    assert energy(fit.dofs) <= energy(start)
    # An early stop ends where the same fit without one, run for as many steps, ends.
    k = fit.iterations
    plain = replace(config, iterations=k, warm_iterations=k, min_decrease=0.0, warm_min_decrease=0.0)
    same = fit_hand_model(depth, INTR, joints, model=model, previous_dofs=previous, config=plain)
    np.testing.assert_array_equal(fit.dofs, same.dofs)
    if min_decrease >= 1.0 and k < iterations:  # any accepted step buys too little: it was step k
        assert energy(fit.dofs) < energy(start)


def test_the_template_is_scaled_to_the_joints_bone_lengths():
    big = User.from_index(3).hand_model()
    joints = forward_kinematics(np.zeros(cv.N_DOF), big).joints
    m = model_for_joints(joints * 1.1)
    ratio = np.median(m.phalange_lengths / big.phalange_lengths)
    assert abs(ratio - 1.1) < 0.04
    assert model_for_joints(joints, "left").side == "left"
    assert model_for_joints(joints, calibrated=big) is big


def test_a_left_hand_fit_is_the_mirrored_right_hand():
    """The left model is the mirror image of the right: a left-hand render (the same user and DOFs,
    x mirrored) has zero E3D for the mirrored true joints and the fit keeps them."""
    right_model, dofs, kin, depth = _pose("count_2")
    left_model = User.from_index(3, "left").hand_model()
    flip = np.array([-1.0, 1.0, 1.0])
    mirrored = replace(INTR, cx=INTR.width - 1 - INTR.cx)
    left_depth = depth[:, ::-1]
    fit = fit_hand_model(left_depth, mirrored, kin.joints * flip, model=left_model)
    assert fit.model.side == "left"
    assert fit.e3d_start_mm < 0.6
    assert np.linalg.norm(fit.joints - kin.joints * flip, axis=1).max() < 3.0
    # The DOFs measured on the left hand are the right hand's articulation (one DOF vector, one pose).
    np.testing.assert_allclose(fit.dofs[cv.ARTICULATION], dofs[cv.ARTICULATION], atol=0.05)


def test_the_mirrored_model_and_dofs_pose_the_mirror_image():
    from handfusion.hand.model import default_hand
    from handfusion.sensors.depth.model_fit import mirror_dofs, mirror_model
    from handfusion.sim.motion import random_motion

    right = User.from_index(5).hand_model()
    left = mirror_model(right)
    assert left.side == "left" and mirror_model(left).side == "right"
    dofs = random_motion(10, np.random.default_rng(2))[:, : cv.N_DOF]
    a = forward_kinematics(dofs, right).centres
    b = forward_kinematics(mirror_dofs(dofs), left).centres
    np.testing.assert_allclose(b, a * [-1.0, 1.0, 1.0], atol=1e-9)
    # As default_hand builds its left hand.
    t, m = default_hand("left"), mirror_model(default_hand("right"))
    np.testing.assert_allclose(m.rest_centres, t.rest_centres, atol=1e-12)
    np.testing.assert_allclose(m.dof_signs, t.dof_signs)
    np.testing.assert_allclose(m.rest_rotations, t.rest_rotations, atol=1e-12)


# --------------------------------------------------------------------------- in the estimator


@pytest.fixture(scope="module")
def estimator():
    pytest.importorskip("onnxruntime")
    from handfusion.sensors.depth.estimator import DepthPoseEstimator

    return DepthPoseEstimator.default()


def test_the_estimator_fits_the_model_and_reports_its_errors(estimator):
    from handfusion.sensors.depth.estimator import DepthPoseSequence
    from handfusion.sensors.depth.synth import SceneConfig, frame_rng, synth_frame

    fits, net, fitted = [], [], []
    for i in range(6):
        fr = synth_frame(frame_rng(99, i), SceneConfig.test())
        plain = estimator.estimate(fr.depth, fr.intrinsics, fit_model=False)
        pose = estimator.estimate(fr.depth, fr.intrinsics, fit_model=True)
        if not plain.hand_found:
            continue
        assert plain.fit is None and pose.fit is not None
        assert "fit" in pose.timings and pose.timings["total"] >= pose.timings["fit"]
        np.testing.assert_allclose(pose.fit.start_joints, plain.joints)
        np.testing.assert_allclose(pose.joints, pose.fit.joints)
        np.testing.assert_array_equal(pose.joints_before_fit, plain.joints)  # what a pose sequence keeps of the fit
        assert plain.joints_before_fit is plain.joints
        kept = DepthPoseSequence.from_poses([pose, plain])
        np.testing.assert_array_equal(kept.network_joints, [plain.joints, plain.joints])
        np.testing.assert_array_equal(kept.pose(0).joints_before_fit, plain.joints)
        assert np.all(pose.confidence <= plain.confidence + 1e-12)  # the fit only lowers confidences
        fits.append(pose.fit)
        net.append(np.linalg.norm(plain.joints - fr.joints, axis=1).mean())
        fitted.append(np.linalg.norm(pose.joints - fr.joints, axis=1).mean())
    assert len(fits) >= 5
    assert np.median([f.e3d_mm for f in fits]) < np.median([f.e3d_start_mm for f in fits])
    assert np.mean(fitted) < np.mean(net) + 1.0  # no worse (evaluate-depth over 500 frames: 6.82 -> 6.44 mm)


def test_a_mirrored_synthetic_frame_is_fitted_as_a_left_hand(estimator):
    from handfusion.sensors.depth.synth import SceneConfig, frame_rng, synth_frame

    fr = synth_frame(frame_rng(4242, 0), SceneConfig.test())
    intr = replace(fr.intrinsics, cx=fr.intrinsics.width - 1 - fr.intrinsics.cx)
    truth = fr.joints * [-1.0, 1.0, 1.0]  # the right hand's mirror image is a left hand
    pose = estimator.estimate(fr.depth[:, ::-1], intr, side="left", fit_model=True)
    assert pose.hand_found and pose.fit is not None and pose.fit.model.side == "left"
    assert np.linalg.norm(pose.joints - truth, axis=1).mean() < 15.0
    assert pose.fit.e3d_mm < 4.0
    # Estimated as a right hand the mirrored frame fits worse: the side matters.
    wrong = estimator.estimate(fr.depth[:, ::-1], intr, side="right", fit_model=True)
    assert (
        not wrong.hand_found
        or np.linalg.norm(wrong.joints - truth, axis=1).mean() > np.linalg.norm(pose.joints - truth, axis=1).mean()
    )
