"""The model fit's compiled kernels against independent expectations: the posed centres and their
closed-form derivatives against forward kinematics and its finite differences, the culled distance
and the sphere-decided gate against the full distance, the silhouette terms against a plain numpy
brute force, and the analytic Jacobian and normal equations against finite differences and the
dense product."""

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
from handfusion.sensors.depth.fit_energy import jacobian, normal_equations, residuals, silhouette_terms
from handfusion.sensors.depth.model_fit import (
    FitConfig,
    _geometry,
    near_surface,
    observe_hand,
    posed_centres,
    surface_distance,
    surface_distance_reference,
)
from handfusion.sim.depth import render
from handfusion.sim.motion import GESTURES, PALM_TO_CAMERA
from handfusion.sim.users import User

INTR = CameraIntrinsics.sr300_like()


def _random_dofs(rng, spin: float = 1.5) -> np.ndarray:
    dofs = np.zeros(cv.N_DOF)
    dofs[cv.GLOBAL_TRANSLATION] = rng.normal(0.0, 100.0, 3)
    dofs[cv.GLOBAL_ROTATION] = rng.normal(0.0, spin, 3)
    dofs[cv.WRIST_DOFS] = rng.uniform(-0.6, 0.6, 2)
    dofs[cv.ARTICULATION] = rng.uniform(-0.4, 1.2, len(cv.ARTICULATION))
    return dofs


@settings(max_examples=25)
@given(st.integers(0, 10_000), st.sampled_from(["right", "left"]), st.sampled_from([0.0, 1e-9, 1.5, 3.0]))
def test_posed_centres_and_their_derivatives_match_forward_kinematics(seed, side, spin):
    rng = np.random.default_rng(seed)
    model = User.from_index(seed % 20, side).hand_model()
    dofs = _random_dofs(rng, spin)
    centres, deriv = posed_centres(dofs, model)
    np.testing.assert_allclose(centres, forward_kinematics(dofs, model).centres, atol=1e-9)
    h = 1e-6
    eye = np.eye(cv.N_DOF)
    fd = np.stack(
        [
            (forward_kinematics(dofs + h * eye[k], model).centres - forward_kinematics(dofs - h * eye[k], model).centres)
            / (2 * h)
            for k in range(cv.N_DOF)
        ]
    )
    np.testing.assert_allclose(deriv, fd, atol=1e-6 * max(1.0, np.abs(fd).max()))
    assert posed_centres(dofs, model, derivatives=False)[1] is None


def test_posed_centres_rejects_dofs_of_the_wrong_shape():
    with pytest.raises(ValueError, match="DOFs"):
        posed_centres(np.zeros(cv.N_DOF_WITH_TWIST), User.from_index(0).hand_model())


@settings(max_examples=8)
@given(st.integers(0, 10_000), st.floats(3.0, 40.0))
def test_the_culled_distance_is_the_full_one_and_the_hull_distance(seed, spread_mm):
    rng = np.random.default_rng(seed)
    model = User.from_index(seed % 20).hand_model()
    geo = _geometry(model)
    c = forward_kinematics(_random_dofs(rng), model).centres
    pts = c[rng.integers(len(c), size=600)] + rng.normal(0.0, spread_mm, (600, 3))
    culled, full = surface_distance(pts, c, model.radii, geo), surface_distance(pts, c, model.radii, geo, cull=False)
    for a, b in zip(culled, full):
        np.testing.assert_array_equal(a, b)
    # Outside the hand: the distance to the densely sampled hull of interpolated spheres.
    ref = surface_distance_reference(pts, c, model.radii, geo)
    out = ref > 0.5
    np.testing.assert_allclose(culled[0][out], ref[out], atol=0.2)
    # Inside: the reference (a subset of the hull) says inside as well, or is within its sampling.
    assert np.all(ref[culled[0] < -0.5] < 0.5)


@pytest.mark.parametrize("gate", [4.0, 12.0, 30.0, 60.0])
def test_the_gate_decided_by_spheres_is_the_distance_gate(gate):
    rng = np.random.default_rng(int(gate))
    model = User.from_index(7).hand_model()
    geo = _geometry(model)
    c = forward_kinematics(_random_dofs(rng), model).centres
    pts = c[rng.integers(len(c), size=4000)] + rng.normal(0.0, 30.0, (4000, 3))
    expected = np.abs(surface_distance(pts, c, model.radii, geo, cull=False)[0]) <= gate
    assert 0.05 < expected.mean() < 0.98
    np.testing.assert_array_equal(near_surface(pts, c, model.radii, geo, gate), expected)


# --------------------------------------------------------------------------- the energy


def _scene(gesture="count_2", roll=0.3, tilt=0.2, user=3):
    model = User.from_index(user).hand_model()
    dofs = np.zeros(cv.N_DOF)
    dofs[cv.ARTICULATION] = GESTURES[gesture]
    dofs[cv.GLOBAL_ROTATION] = rotvec_from_matrix(rotation_z(roll) @ rotation_x(tilt) @ PALM_TO_CAMERA)
    kin = forward_kinematics(dofs, model)
    dofs[cv.GLOBAL_TRANSLATION] += np.array([0.0, 0.0, 450.0]) - kin.joints.mean(axis=0)
    kin = forward_kinematics(dofs, model)
    depth = render(kin.centres, model, INTR, (), 200.0).depth_mm.astype(np.float64)
    # A start off the truth, so that residuals and silhouette offsets are not all zero.
    start = dofs.copy()
    start[cv.ARTICULATION] += np.random.default_rng(1).normal(0.0, 0.15, len(cv.ARTICULATION))
    start[cv.GLOBAL_TRANSLATION] += [4.0, -3.0, 5.0]
    hand = observe_hand(depth, INTR, forward_kinematics(start, model).centres, model)
    return model, dofs, start, kin, hand


def _silhouette_numpy(samples, radii_s, hand, intr, config):
    """The silhouette terms written plainly: every sample against every sampled silhouette pixel."""
    uv = intr.project(samples)
    u0, v0 = hand.origin
    hh, ww = hand.mask.shape
    offset, conflict = np.zeros_like(uv), np.zeros(len(uv))
    for k, (u, v) in enumerate(uv):
        if not np.isfinite([u, v]).all():
            continue
        col, row = int(np.floor(u + 0.5)) - u0, int(np.floor(v + 0.5)) - v0
        if 0 <= col < ww and 0 <= row < hh and hand.mask[row, col]:
            conflict[k] = min(samples[k, 2] - radii_s[k] + config.front_tolerance_mm - hand.window_mm[row, col], 0.0)
        elif -0.5 <= u <= intr.width - 0.5 and -0.5 <= v <= intr.height - 0.5:
            d = np.array([u, v]) - hand.silhouette_px
            offset[k] = d[np.argmin((d**2).sum(axis=1))]
    return offset, conflict


def test_the_silhouette_kernel_matches_a_plain_brute_force():
    model, dofs, start, kin, hand = _scene()
    rng = np.random.default_rng(3)
    config = FitConfig()
    for shift in ([0.0, 0.0, 0.0], [25.0, -10.0, -30.0], [-60.0, 40.0, 20.0]):
        c = forward_kinematics(start, model).centres + shift
        samples = np.concatenate([c, c[rng.integers(len(c), size=40)] + rng.normal(0.0, 8.0, (40, 3))])
        radii = np.concatenate([model.radii, rng.uniform(4.0, 10.0, 40)])
        samples[-1, 2] = -5.0  # behind the camera: nothing
        got = silhouette_terms(samples, radii, hand, INTR, config)
        want = _silhouette_numpy(samples, radii, hand, INTR, config)
        assert np.abs(want[0]).sum() > 0  # some samples lie outside the silhouette
        np.testing.assert_allclose(got[0], want[0], atol=1e-12)
        np.testing.assert_allclose(got[1], want[1], atol=1e-12)


def _energy_at(dofs, model, hand, config, joints, start_w, prev):
    c, _ = posed_centres(dofs, model, derivatives=False)
    return residuals(dofs, c, model, hand, INTR, config, joints, start_w, prev)


def test_the_analytic_jacobian_matches_finite_differences():
    model, dofs, start, kin, hand = _scene()
    config = replace(FitConfig(), huber_mm=1e6)  # the Huber weights held at one (they are IRLS weights)
    start_w = np.full(cv.N_HD_JOINTS, 0.2)
    prev = start + 0.01
    c, dc = posed_centres(start, model)
    r, parts = residuals(start, c, model, hand, INTR, config, kin.joints, start_w, prev)
    jac = jacobian(dc, parts, model, INTR, config, start_w, True)
    assert jac.shape == (len(r), cv.N_DOF)
    h = 1e-5
    eye = np.eye(cv.N_DOF)
    fd = np.stack(
        [
            (
                _energy_at(start + h * eye[k], model, hand, config, kin.joints, start_w, prev)[0]
                - _energy_at(start - h * eye[k], model, hand, config, kin.joints, start_w, prev)[0]
            )
            / (2 * h)
            for k in range(cv.N_DOF)
        ],
        axis=1,
    )
    n_pts, n_s = len(parts[0]), len(parts[5])
    # Data rows: the envelope theorem is exact where the closest block does not change within the
    # step (nearly every point; a few sit on the boundary between two blocks' regions).
    data = np.abs(jac[:n_pts] - fd[:n_pts]).max(axis=1) < 1e-4 * max(1.0, np.abs(fd[:n_pts]).max())
    assert data.mean() > 0.97
    # The network-joint and temporal priors: exact.
    np.testing.assert_allclose(jac[n_pts + 3 * n_s :], fd[n_pts + 3 * n_s :], atol=1e-5)
    # Silhouette rows pulled: the projection's derivative times the pull's fixed scale (mm per px
    # at the sample's depth, whose own change is left out).
    samples = parts[5]
    pulled = np.flatnonzero(parts[9] > 0)
    assert len(pulled) > 0
    proj = np.stack(
        [
            (
                INTR.project(_energy_at(start + h * eye[k], model, hand, config, kin.joints, start_w, prev)[1][5])
                - INTR.project(_energy_at(start - h * eye[k], model, hand, config, kin.joints, start_w, prev)[1][5])
            )
            / (2 * h)
            for k in range(cv.N_DOF)
        ],
        axis=-1,
    )  # (K, 2, D)
    scale = config.silhouette_weight * samples[:, 2] / INTR.fx
    for k in pulled:
        np.testing.assert_allclose(jac[n_pts + 2 * k], scale[k] * proj[k, 0], rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(jac[n_pts + 2 * k + 1], scale[k] * proj[k, 1], rtol=1e-4, atol=1e-6)


@settings(max_examples=10, deadline=None)
@given(
    st.sampled_from(["open", "count_2", "relaxed"]),
    st.floats(-0.8, 0.8),
    st.floats(-6.0, 6.0),
    st.booleans(),
    st.sampled_from([0.0, 0.25, 1.0]),
)
def test_the_compiled_residuals_are_the_numpy_expressions_bit_for_bit(gesture, roll, shift_mm, tracking, slack):
    from handfusion.sensors.depth.fit_energy import residuals_reference

    model, dofs, start, kin, hand = _scene(gesture, roll=roll)
    config = replace(FitConfig(), silhouette_slack=slack)
    moved = start.copy()
    moved[cv.GLOBAL_TRANSLATION] += [shift_mm, -shift_mm, 0.5 * shift_mm]  # samples outside the silhouette too
    start_w = np.random.default_rng(5).uniform(0.05, 0.2, cv.N_HD_JOINTS)
    prev = start - 0.03 if tracking else None
    c, _ = posed_centres(moved, model)
    r, parts = residuals(moved, c, model, hand, INTR, config, kin.joints, start_w, prev)
    r_ref, parts_ref = residuals_reference(moved, c, model, hand, INTR, config, kin.joints, start_w, prev)
    np.testing.assert_array_equal(r, r_ref)
    for got, want in zip(parts, parts_ref):
        np.testing.assert_array_equal(got, want)
    assert np.any(parts[7] != 0.0) and np.any(parts[4] < 1.0)  # pulled samples and Huber-weighted points


@pytest.mark.parametrize("tracking", [False, True])
def test_the_normal_equations_are_the_dense_products(tracking):
    model, dofs, start, kin, hand = _scene("open", roll=-0.4)
    config = FitConfig()
    start_w = np.random.default_rng(2).uniform(0.05, 0.2, cv.N_HD_JOINTS)
    prev = start - 0.02 if tracking else None
    c, dc = posed_centres(start, model)
    r, parts = residuals(start, c, model, hand, INTR, config, kin.joints, start_w, prev)
    jac = jacobian(dc, parts, model, INTR, config, start_w, tracking)
    hess, g = normal_equations(dc, parts, r, model, INTR, config, start_w, tracking)
    np.testing.assert_allclose(hess, jac.T @ jac, rtol=1e-10, atol=1e-9 * np.abs(hess).max())
    np.testing.assert_allclose(g, jac.T @ r, rtol=1e-10, atol=1e-9 * np.abs(g).max())
    np.testing.assert_array_equal(hess, hess.T)


def test_an_early_stop_ends_the_iterations_after_a_step_that_buys_too_little():
    from handfusion.sensors.depth.model_fit import fit_hand_model

    model, dofs, start, kin, hand = _scene()
    depth = render(kin.centres, model, INTR, (), 200.0).depth_mm.astype(np.float64)
    start_joints = forward_kinematics(start, model).joints
    fits = {
        name: fit_hand_model(depth, INTR, start_joints, model=model, config=replace(FitConfig(), **kw))
        for name, kw in {
            "one": {"iterations": 1},
            "stop": {"iterations": 5, "min_decrease": 1.0},  # any accepted step buys too little
            "all": {"iterations": 5},
        }.items()
    }
    assert fits["one"].e3d_mm < fits["one"].e3d_start_mm  # the first step was accepted ...
    np.testing.assert_array_equal(fits["stop"].dofs, fits["one"].dofs)  # ... and was the last
    assert fits["all"].e3d_mm < fits["one"].e3d_mm
