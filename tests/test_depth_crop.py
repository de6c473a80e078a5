"""The crop the network sees (``crop_hand``) against its numpy form: the same input image, points and
valid mask, bit for bit, wherever the cube lies (in the image, across its border, outside it)."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from handfusion.camera import CameraIntrinsics
from handfusion.sensors.depth.crop import CropConfig, crop_hand


def _grid_pixels(centre_px, scale_px, n, limit):
    """Nearest image index and in-image flag of ``n`` crop pixel centres along one axis (numpy)."""
    a = (np.arange(n) + 0.5) * (2.0 / n) - 1.0
    idx = np.floor(centre_px + a * scale_px + 0.5).astype(np.intp)
    inside = (idx >= 0) & (idx < limit)
    return np.clip(idx, 0, limit - 1), inside


def crop_reference(depth_mm, intrinsics, centre):
    """``(image, points, valid)`` as numpy forms them (the crop before its compiled kernels)."""
    config = CropConfig()
    c = np.asarray(centre, float)
    h = config.half_mm
    centre_px = np.array([intrinsics.fx * c[0] / c[2] + intrinsics.cx, intrinsics.fy * c[1] / c[2] + intrinsics.cy])
    scale_px = np.array([intrinsics.fx * h / c[2], intrinsics.fy * h / c[2]])
    height, width = intrinsics.shape

    def sample(n):
        ui, iu = _grid_pixels(centre_px[0], scale_px[0], n, width)
        vi, iv = _grid_pixels(centre_px[1], scale_px[1], n, height)
        z = depth_mm[vi[:, None], ui[None, :]]
        return np.where(iv[:, None] & iu[None, :], z, 0.0).astype(np.float32), ui, vi

    z, _, _ = sample(config.size)
    rel = (z - np.float32(c[2])) / np.float32(h)
    image = np.where(z > 0, np.clip(rel, -1.0, 1.0), 1.0).astype(np.float32)
    zo, ui, vi = sample(config.out_size)
    valid = (zo > 0) & (np.abs(zo - c[2]) <= h)
    xs, ys = intrinsics.ray_slopes(ui, vi)
    points = np.empty(zo.shape + (3,), np.float32)
    points[..., 0] = zo * xs[None, :] - c[0]
    points[..., 1] = zo * ys[:, None] - c[1]
    points[..., 2] = zo - c[2]
    points[~valid] = 0.0
    return image, points, valid


@given(
    st.integers(0, 10_000),
    st.floats(-400.0, 400.0),
    st.floats(-300.0, 300.0),
    st.floats(60.0, 1500.0),
    st.sampled_from([np.float32, np.float64, np.uint16]),
)
def test_crop_is_its_numpy_form_bit_for_bit(seed, x, y, z, dtype):
    rng = np.random.default_rng(seed)
    intr = CameraIntrinsics.sr300_like()
    depth = rng.uniform(100.0, 1200.0, intr.shape)
    depth[rng.random(intr.shape) < 0.3] = 0.0
    depth = depth.astype(dtype)
    crop = crop_hand(depth, intr, [x, y, z])
    image, points, valid = crop_reference(depth, intr, [x, y, z])
    np.testing.assert_array_equal(crop.image, image)
    np.testing.assert_array_equal(crop.points, points)
    np.testing.assert_array_equal(crop.valid, valid)
    assert crop.image.dtype == np.float32 and crop.points.dtype == np.float32


def test_crop_of_a_flat_wall_at_the_centre_depth():
    intr = CameraIntrinsics.sr300_like()
    depth = np.full(intr.shape, 500.0, np.float32)
    depth[:, :40] = 0.0  # no data at the left edge
    crop = crop_hand(depth, intr, [0.0, 0.0, 500.0])
    assert np.all(crop.image == 0.0)  # every sample at the centre's depth
    assert crop.valid.all()
    np.testing.assert_allclose(crop.points[..., 2], 0.0)
    assert np.abs(crop.points[..., :2]).max() <= 125.0 + 1.0  # within the cube's front face
    far = crop_hand(depth, intr, [-600.0, 0.0, 500.0])  # the cube left of the image: no depth there
    assert np.all(far.image == 1.0) and not far.valid.any()
