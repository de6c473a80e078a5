"""The estimator's frame preparation (``prepare.depth_mm``) is its numpy form, bit for bit, for every
numeric dtype a frame may come in."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from handfusion.sensors.depth.prepare import depth_mm, prepare_reference

DTYPES = ["u1", "u2", "u4", "i2", "i4", "i8", "f2", "f4", "f8", ">u2", ">f4"]


@given(st.integers(0, 10_000), st.sampled_from(DTYPES), st.sampled_from([0.125, 1.0, 0.001, 1000.0]))
def test_depth_mm_is_the_numpy_preparation(seed, dtype, unit):
    rng = np.random.default_rng(seed)
    dt = np.dtype(dtype)
    if dt.kind == "f":
        a = rng.uniform(-10.0, 5000.0, (12, 17)).astype(dt)
        a.flat[rng.integers(0, a.size, 4)] = [np.nan, np.inf, -np.inf, 0.0]
    else:
        info = np.iinfo(dt)
        a = rng.integers(max(info.min, -100), min(info.max, 70_000), (12, 17), endpoint=True).astype(dt)
        a.flat[rng.integers(0, a.size, 2)] = info.max  # saturated where unsigned
    got, want = depth_mm(a, unit), prepare_reference(a, unit)
    assert got[0].dtype == np.float32 and got[0].shape == a.shape
    np.testing.assert_array_equal(got[0], want[0])
    assert got[1:] == want[1:]


@pytest.mark.parametrize(
    "counts, unit, expect",
    [
        ([[8000, 0], [65535, 4]], 0.125, [[1000.0, 0.0], [0.0, 0.0]]),  # saturated and under 1 mm zeroed
        ([[2.0, np.nan], [2e5, 500.0]], 1.0, [[2.0, 0.0], [0.0, 500.0]]),  # NaN and over 100 m zeroed
    ],
)
def test_depth_mm_zeroes_what_carries_no_depth(counts, unit, expect):
    a = np.array(counts, np.uint16 if isinstance(counts[0][0], int) else np.float64)
    mm, had, usable = depth_mm(a, unit)
    np.testing.assert_array_equal(mm, np.array(expect, np.float32))
    assert had and usable
    assert depth_mm(np.full((2, 2), 4, np.uint16), 0.125)[1:] == (True, False)  # depth, all under 1 mm
    assert depth_mm(np.zeros((2, 2), np.uint16), 0.125)[1:] == (False, False)
