"""Pose-accuracy metrics: joint errors, MPJPE modes, Procrustes, PCK, AUROC, angle error tables."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation

from handfusion import conventions as cv
from handfusion.eval import metrics as m
from handfusion.eval.angle_table import FLEXION_LABELS, SUPPLEMENT_JOINTS
from handfusion.hand.kinematics import forward_kinematics

from conftest import dofs_within_limits, rotvecs, translations, unit_poses

scales = st.floats(0.5, 2.0)


def _hand_joints(unit) -> np.ndarray:
    """``(4, 21, 3)`` mm joints of four posed hands in front of the camera."""
    return forward_kinematics(dofs_within_limits(unit, translation=[0.0, 0.0, 450.0])).joints


def _similarity_expectation(pred, truth, scale):
    """One frame's best similarity, computed independently with scipy's Kabsch solver."""
    xc, yc = pred - pred.mean(0), truth - truth.mean(0)
    rot, _ = Rotation.align_vectors(yc, xc)  # proper rotation taking xc onto yc
    rx = rot.apply(xc)
    c = (yc * rx).sum() / (xc**2).sum() if scale else 1.0
    return c * rx + truth.mean(0)


def _signed_volume(points) -> float:
    return float(np.linalg.det(points[1:4] - points[0]))


# --------------------------------------------------------------------------- joint errors


def test_joint_errors_are_euclidean_and_nan_where_missing():
    truth = np.zeros((2, 3, 3))
    pred = np.array([[[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [1.0, 2.0, 2.0]], [[np.nan, 0.0, 0.0]] * 3])
    pred[1, 2] = [0.0, 0.0, 7.0]
    errors = m.joint_errors(pred, truth)
    assert errors.shape == (2, 3)
    np.testing.assert_allclose(errors[0], [5.0, 0.0, 3.0])
    assert np.isnan(errors[1, :2]).all() and errors[1, 2] == 7.0


@given(unit_poses, translations)
def test_root_relative_is_invariant_to_translation(unit, shift):
    joints = _hand_joints(unit)
    rel = m.root_relative(joints)
    np.testing.assert_allclose(m.root_relative(joints + shift), rel, atol=1e-9)
    np.testing.assert_array_equal(rel[:, cv.WRIST], 0.0)
    # Distances to the root are unchanged.
    np.testing.assert_allclose(
        np.linalg.norm(rel, axis=-1),
        np.linalg.norm(joints - joints[:, :1], axis=-1),
        atol=1e-9,
    )
    other = m.root_relative(joints, root=cv.HD_INDEX["middle_mcp"])
    np.testing.assert_array_equal(other[:, cv.HD_INDEX["middle_mcp"]], 0.0)


# --------------------------------------------------------------------------- Procrustes


@given(unit_poses, rotvecs, translations, scales)
def test_procrustes_undoes_a_similarity(unit, rotvec, shift, scale):
    truth = _hand_joints(unit)
    moved = scale * Rotation.from_rotvec(rotvec).apply(truth.reshape(-1, 3)).reshape(truth.shape)
    moved = moved + shift
    np.testing.assert_allclose(m.procrustes_align(moved, truth), truth, atol=1e-6)
    assert m.mpjpe(moved, truth, "procrustes") < 1e-6
    # Without scale the fit is rigid: the shape keeps pred's size, centred on the truth's centroid.
    rigid = m.procrustes_align(moved, truth, scale=False)
    np.testing.assert_allclose(_pairwise(rigid), _pairwise(moved), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rigid.mean(-2), truth.mean(-2), atol=1e-9)


def _pairwise(joints) -> np.ndarray:
    return np.linalg.norm(joints[..., :, None, :] - joints[..., None, :, :], axis=-1)


@settings(max_examples=50, deadline=None)
@given(
    unit_poses,
    hnp.arrays(float, (4, 21, 3), elements=st.floats(-15.0, 15.0)),
    st.booleans(),
)
def test_procrustes_matches_an_independent_solution_on_noisy_joints(unit, noise, scale):
    truth = _hand_joints(unit)
    pred = Rotation.from_rotvec([0.3, -1.0, 0.5]).apply(truth.reshape(-1, 3)).reshape(truth.shape)
    pred = 1.3 * pred + noise + [40.0, -10.0, 5.0]
    aligned = m.procrustes_align(pred, truth, scale=scale)
    for f in range(len(truth)):
        expected = _similarity_expectation(pred[f], truth[f], scale)
        np.testing.assert_allclose(aligned[f], expected, atol=1e-6)


def test_procrustes_keeps_handedness_of_a_mirrored_hand():
    truth = _hand_joints(np.full((4, len(cv.ARTICULATION)), 0.4))
    mirrored = truth * [-1.0, 1.0, 1.0]  # a left hand: no rotation can match it
    aligned = m.procrustes_align(mirrored, truth)
    for f in range(len(truth)):
        # A reflection would flip the signed volume; a proper rotation keeps it.
        assert np.sign(_signed_volume(aligned[f])) == np.sign(_signed_volume(mirrored[f]))
        np.testing.assert_allclose(aligned[f], _similarity_expectation(mirrored[f], truth[f], True), atol=1e-6)
    assert m.mpjpe(mirrored, truth, "procrustes") > 1.0


def test_procrustes_is_batched_over_leading_dims_and_nan_frames_stay_nan():
    rng = np.random.default_rng(4)
    truth = _hand_joints(rng.uniform(size=(4, len(cv.ARTICULATION))))
    pred = truth + rng.normal(0.0, 5.0, truth.shape)
    whole = m.procrustes_align(pred, truth)
    grid = m.procrustes_align(pred.reshape(2, 2, 21, 3), truth.reshape(2, 2, 21, 3))
    np.testing.assert_allclose(grid.reshape(whole.shape), whole, atol=1e-9)
    broken = pred.copy()
    broken[1, 5, 2] = np.nan
    out = m.procrustes_align(broken, truth)
    assert np.isnan(out[1]).all()
    np.testing.assert_allclose(out[[0, 2, 3]], whole[[0, 2, 3]], atol=1e-9)
    truth_broken = truth.copy()
    truth_broken[2, 0, 0] = np.nan
    assert np.isnan(m.procrustes_align(pred, truth_broken)[2]).all()


# --------------------------------------------------------------------------- MPJPE


def test_mpjpe_hand_made_example():
    truth = np.array([[[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]]])
    pred = truth + [5.0, 0.0, 0.0]
    pred[0, 2] += [0.0, 3.0, 4.0]
    # Absolute errors 5, 5, sqrt(5² + 3² + 4²); wrist-relative 0, 0, 5.
    assert m.mpjpe(pred, truth) == pytest.approx((10.0 + np.sqrt(50.0)) / 3.0)
    assert m.mpjpe(pred, truth, "root_relative") == pytest.approx(5.0 / 3.0)
    pa = m.mpjpe(pred, truth, "procrustes")
    assert 0.0 < pa < 5.0 / 3.0  # the free rotation and scale can only help
    # A frame with no output changes nothing; neither does a missing joint's absence.
    padded_pred = np.concatenate([pred, np.full((1, 3, 3), np.nan)])
    padded_truth = np.concatenate([truth, truth])
    assert m.mpjpe(padded_pred, padded_truth) == pytest.approx(m.mpjpe(pred, truth))
    assert m.mpjpe(padded_pred, padded_truth, "procrustes") == pytest.approx(pa)
    assert np.isnan(m.mpjpe(np.full((1, 3, 3), np.nan), truth))
    with pytest.raises(ValueError, match="mode"):
        m.mpjpe(pred, truth, "pa")


# --------------------------------------------------------------------------- PCK and AUROC

error_arrays = hnp.arrays(
    float,
    st.integers(0, 60),
    elements=st.one_of(st.floats(0.0, 80.0), st.just(np.nan), st.just(np.inf)),
)


@given(error_arrays, hnp.arrays(float, st.integers(1, 12), elements=st.floats(0.0, 60.0)))
def test_pck_curve_is_monotone_and_counts_errors(errors, thresholds):
    curve = m.pck_curve(errors, np.sort(thresholds))
    kept = [e for e in errors.tolist() if not np.isnan(e)]
    if not kept:
        assert np.isnan(curve).all()
        return
    expected = [sum(e <= t for e in kept) / len(kept) for t in np.sort(thresholds)]
    np.testing.assert_allclose(curve, expected)
    assert np.all(np.diff(curve) >= 0.0) and curve.min() >= 0.0 and curve.max() <= 1.0
    assert m.pck(errors, thresholds[0]) == pytest.approx(sum(e <= thresholds[0] for e in kept) / len(kept))


def test_pck_default_thresholds_auc_and_misses():
    assert m.pck_curve(np.zeros(5)).shape == (51,)
    assert m.pck_auc(np.zeros((3, 21))) == pytest.approx(1.0)
    assert m.pck_auc(np.full(7, 60.0)) == 0.0
    # Every error at 25 mm: 0 up to 24 mm, 1 from 25 mm; the trapezoid ramps over 24–25 mm.
    assert m.pck_auc(np.full(4, 25.0)) == pytest.approx((25.0 + 0.5) / 50.0)
    # No hand found (inf) is a miss; no output (NaN) is left out.
    assert m.pck([1.0, np.inf], 20.0) == 0.5
    assert m.pck([1.0, np.nan], 20.0) == 1.0


@settings(deadline=None)  # the first example imports scipy.stats
@given(
    hnp.arrays(float, 30, elements=st.integers(0, 6).map(float)),
    hnp.arrays(bool, 30),
)
def test_auroc_is_the_pairwise_win_rate(scores, positives):
    pos, neg = scores[positives], scores[~positives]
    result = m.auroc(scores, positives)
    if not pos.size or not neg.size:
        assert np.isnan(result)
        return
    wins = sum((p > n) + 0.5 * (p == n) for p in pos for n in neg)
    assert result == pytest.approx(wins / (pos.size * neg.size))


def test_depth_evaluation_uses_these_metrics():
    from handfusion.eval import depth_benchmark

    assert depth_benchmark.auroc is m.auroc and depth_benchmark.pck is m.pck and depth_benchmark.pck_auc is m.pck_auc


# --------------------------------------------------------------------------- angles


def test_angle_error_stats_against_numpy():
    pred = np.array(
        [
            [0.1, 1.0, np.nan],
            [0.4, -1.0, np.nan],
            [np.nan, 0.0, 2.0],
            [0.2, 0.5, np.nan],
        ]
    )
    truth = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, np.inf, 0.0]])
    stats = m.angle_error_stats(pred, truth)
    assert stats.shape == (3, 3)
    col0 = np.array([0.1, 0.4, 0.2])  # the NaN row is left out
    col1 = np.array([1.0, 1.0, 0.0])  # the infinite truth is left out
    for j, col in enumerate((col0, col1, np.array([2.0]))):
        np.testing.assert_allclose(stats[j], [np.mean(col), np.median(col), np.var(col)])
    none = m.angle_error_stats(np.full((3, 2), np.nan), np.zeros((3, 2)))
    assert np.isnan(none).all()


def test_angle_error_stats_pools_leading_dims():
    rng = np.random.default_rng(2)
    pred, truth = rng.normal(size=(2, 5, 4)), rng.normal(size=(2, 5, 4))
    np.testing.assert_allclose(
        m.angle_error_stats(pred, truth),
        m.angle_error_stats(pred.reshape(10, 4), truth.reshape(10, 4)),
    )


# Written out by hand from the supplement's naming (angle_table's docstring), not derived.
_LABEL_DOF = {
    "Index Top": "index_dip_flexion",
    "Middle Bottom": "middle_mcp_flexion",
    "Ring Top": "ring_dip_flexion",
    "Pinky Bottom": "pinky_mcp_flexion",
    "Thumb Bottom": "thumb_cmc_flexion",
    "Thumb Middle": "thumb_mcp_flexion",
    "Thumb Top": "thumb_ip_flexion",
    "Ring Middle": "ring_pip_flexion",
    "Index Abduction": "index_mcp_abduction",
    "Thumb Abduction": "thumb_cmc_abduction",
    "Pinky Abduction": "pinky_mcp_abduction",
}


def _flat(table: dict) -> dict:
    return {(label, key): v for label, stats in table.items() for key, v in stats.items()}


def test_angle_error_table_labels_the_right_dofs():
    n = 5
    rng = np.random.default_rng(0)
    truth = rng.uniform(-0.5, 0.5, (n, cv.N_DOF))
    # Each DOF gets its own error size, growing down the rows: |error| = 0.001 * (dof + 1) * row.
    rows = np.arange(1, n + 1)[:, None]
    pred = truth + 1e-3 * (np.arange(cv.N_DOF) + 1) * rows
    table = m.angle_error_table(pred, truth)
    assert set(table) == set(FLEXION_LABELS) | {f"{f.capitalize()} Abduction" for f in cv.FINGERS}
    assert len(table) == 20
    for label, dof_name in _LABEL_DOF.items():
        size = 1e-3 * (cv.DOF_INDEX[dof_name] + 1)
        errors = size * np.arange(1, n + 1)
        assert table[label]["mean_rad"] == pytest.approx(errors.mean())
        assert table[label]["median_rad"] == pytest.approx(np.median(errors))
        assert table[label]["var_rad2"] == pytest.approx(errors.var())
    # The 20-column articulation layout gives the same table.
    for short in (
        m.angle_error_table(pred[:, cv.ARTICULATION], truth),
        m.angle_error_table(pred[:, cv.ARTICULATION], truth[:, cv.ARTICULATION]),
    ):
        assert _flat(short) == pytest.approx(_flat(table))
    assert m.TABLE2_JOINTS is SUPPLEMENT_JOINTS
    with pytest.raises(ValueError, match="articulation"):
        m.angle_error_table(np.zeros((n, 7)), np.zeros((n, 7)))


def test_angle_error_table_has_nan_where_a_method_has_no_output():
    truth = np.zeros((4, len(cv.ARTICULATION)))
    pred = np.full_like(truth, np.nan)
    pred[:2] = 0.1
    table = m.angle_error_table(pred, truth)
    assert table["Index Top"]["mean_rad"] == pytest.approx(0.1)
    assert table["Index Top"]["var_rad2"] == pytest.approx(0.0)
    all_missing = m.angle_error_table(np.full_like(truth, np.nan), truth)
    assert all(np.isnan(v) for stats in all_missing.values() for v in stats.values())
