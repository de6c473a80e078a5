"""The localiser's compiled pieces (``crop_kernels``) give what their scipy and numpy forms give, bit for bit."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy import ndimage

from handfusion.sensors.depth.crop_kernels import dilate8, label_stats, median, percentile, settle, settle_reference

EIGHT = np.ones((3, 3), bool)


@given(hnp.arrays(bool, st.tuples(st.integers(1, 12), st.integers(1, 12))))
def test_dilate8_is_scipys_square_dilation(mask):
    assert np.array_equal(dilate8(mask), ndimage.binary_dilation(mask, structure=EIGHT))


def test_dilate8_reaches_the_eight_neighbours_and_no_further():
    mask = np.zeros((7, 7), bool)
    mask[3, 3] = True
    out = dilate8(mask)
    assert out.sum() == 9 and out[2:5, 2:5].all()
    corner = np.zeros((4, 4), bool)
    corner[0, 0] = True
    assert dilate8(corner).sum() == 4  # cut by the border, nothing wraps round
    assert not dilate8(corner)[-1].any() and not dilate8(corner)[:, -1].any()


@given(st.integers(0, 10_000))
def test_label_stats_are_scipys_per_label_sums_and_means(seed):
    rng = np.random.default_rng(seed)
    d = rng.uniform(150.0, 2000.0, (30, 40)).astype(np.float32)
    labels, n = ndimage.label(rng.random((30, 40)) < 0.45, structure=EIGHT)
    if n == 0:
        return
    index = np.arange(1, n + 1)
    counts, areas, means = label_stats(d, labels, n, 3.7e-5)
    assert np.array_equal(counts, ndimage.sum_labels(np.ones_like(d), labels, index))
    assert np.array_equal(areas, ndimage.sum_labels(d * d * 3.7e-5, labels, index))
    assert np.array_equal(means, ndimage.mean(d, labels, index))


@given(st.integers(0, 10_000), st.integers(0, 1500), st.floats(5.0, 300.0), st.booleans())
def test_settle_is_its_numpy_form_bit_for_bit(seed, n, spread_mm, rounded):
    rng = np.random.default_rng(seed)
    p = rng.normal(0.0, spread_mm, (n, 3)) + [20.0, -40.0, 500.0]
    if rounded:
        p = np.round(p)  # points on the radius exactly
    got, want = settle(p, 95.0), settle_reference(p, 95.0)
    assert (got is None) == (want is None) == (n < 5)
    if want is not None:
        assert np.array_equal(got, want)


def test_settle_finds_the_dense_cluster_not_the_mean():
    rng = np.random.default_rng(1)
    hand = rng.normal([0.0, 0.0, 400.0], 15.0, (300, 3))
    arm = rng.normal([300.0, 0.0, 450.0], 15.0, (100, 3))
    c = settle(np.concatenate([hand, arm]), 95.0, push_mm=10.0)
    assert np.linalg.norm(c - (hand.mean(0) + [0.0, 0.0, 10.0])) < 5.0


@given(st.integers(0, 10_000), st.integers(1, 400), st.booleans())
def test_percentile_and_median_are_numpys_bit_for_bit(seed, n, rounded):
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 100.0, n)
    if rounded:
        x = np.round(x)  # ties, and quantiles falling on a value
    for q in (5, [2, 98], 50, [0, 100], 99.5, 0):
        np.testing.assert_array_equal(percentile(x, q), np.percentile(x, q))
    for y in (x, x.astype(np.float32)):
        assert median(y) == float(np.median(y))


def test_percentile_and_median_of_known_samples():
    x = np.array([4.0, 1.0, 3.0, 2.0])
    assert median(x) == 2.5 and median(x[:3]) == 3.0
    assert percentile(x, 50) == 2.5 and percentile(x, 100) == 4.0 and percentile(x, 0) == 1.0
    np.testing.assert_array_equal(percentile(x, [25, 75]), [1.75, 3.25])
    assert np.isnan(median(np.array([1.0, np.nan, 2.0])))


def jumps_reference(d, ok, footprint_per_mm, config):
    """The depth-jump edges as numpy forms them (the localiser before its compiled kernel)."""
    edge = np.zeros_like(ok)
    dz = np.where(ok, d, np.nan)
    for a, b in (
        ((slice(1, None), slice(None)), (slice(None, -1), slice(None))),
        ((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
    ):
        za, zb = dz[a], dz[b]
        with np.errstate(invalid="ignore"):
            thr = np.maximum(config.step_mm, config.step_footprints * footprint_per_mm * np.fmin(za, zb))
            jump = np.abs(za - zb) > thr
            edge[a] |= jump & (za > zb)
            edge[b] |= jump & ~(za > zb)
    return edge


@given(st.integers(0, 10_000), st.integers(1, 40), st.integers(1, 50), st.floats(0.001, 0.03), st.booleans())
def test_depth_jumps_are_their_numpy_form(seed, h, w, footprint_per_mm, rounded):
    from handfusion.sensors.depth.crop import LocaliserConfig, _jumps

    rng = np.random.default_rng(seed)
    d = rng.uniform(150.0, 2000.0, (h, w)).astype(np.float32)
    if rounded:
        d = np.round(d / 20.0) * 20.0  # steps at the threshold exactly
    ok = rng.random((h, w)) < 0.8
    config = LocaliserConfig()
    assert np.array_equal(_jumps(d, ok, footprint_per_mm, config), jumps_reference(d, ok, footprint_per_mm, config))


@given(hnp.arrays(bool, st.tuples(st.integers(1, 20), st.integers(1, 20))))
def test_label8_is_scipys_labelling(mask):
    from handfusion.sensors.depth.crop_kernels import label8

    labels, n = label8(mask)
    want, m = ndimage.label(mask, structure=EIGHT)
    assert n == m and labels.dtype == want.dtype
    assert np.array_equal(labels, want)


def test_label8_joins_diagonals_and_numbers_in_raster_order():
    from handfusion.sensors.depth.crop_kernels import label8

    mask = np.array([[0, 0, 1, 0, 1], [1, 0, 0, 1, 0], [0, 1, 0, 0, 0], [1, 0, 0, 1, 1]], bool)
    labels, n = label8(mask)
    # (0,2) and (0,4) meet through (1,3): one V; the left column's pixels meet diagonally
    assert n == 3
    assert labels[0, 2] == labels[0, 4] == labels[1, 3] == 1
    assert labels[1, 0] == labels[2, 1] == labels[3, 0] == 2
    assert labels[3, 3] == labels[3, 4] == 3
