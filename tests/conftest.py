"""Shared test fixtures: where the reference data lives, and seeded pose strategies."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from handfusion import conventions as cv

# Tests never assert on wall-clock time nor sleep to let something happen: code that waits on a clock
# takes it injected (``RecordingWriter(clock=...)``, the live sources' ``monotonic=...``), and a test
# that needs a thread or process waits on an event, a condition or a poll whose timeout only guards
# against a hang.  Hypothesis's default 200 ms deadline is such an assertion too: an example's first
# call may compile a numba kernel (0.6 s on a cold cache).
settings.register_profile("handfusion", deadline=None)
settings.load_profile("handfusion")

#: ``../shared/data`` beside the repository (absent in a user's clone).
SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session", autouse=True)
def private_cache(tmp_path_factory):
    """Caches the commands keep (the depth estimates of ``evaluate``) go to a folder of the test run,
    not the user's ``~/.cache`` (subprocesses inherit it)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="session")
def wear_normalised_ridge():
    """A ridge glove model on per-wear normalised readings, 12 simulated users of 2 wears (built once:
    it takes seconds, and the wear tests of several modules read it)."""
    from handfusion.sensors.glove.data import simulate_dataset
    from handfusion.sensors.glove.train import fit_ridge_model, fit_wear_normalised

    def plain_ridge(readings, angles, sensor_names=None, output_names=None, groups=None):
        return fit_ridge_model(readings, angles, sensor_names, output_names)

    x, y, wears = simulate_dataset(range(100, 112), 2, 1.5, np.random.default_rng(3))
    return fit_wear_normalised(plain_ridge, x, y, wears)


def shared_data(name: str) -> Path:
    """Path to a reference data folder, or skip the test with the reason."""
    path = SHARED_DATA / name
    if not path.exists():
        pytest.skip(f"reference data {path} is absent (it lives in ../shared/data beside the repository)")
    return path


def dofs_within_limits(unit: np.ndarray, translation=None, rotvec=None) -> np.ndarray:
    """Map ``unit (..., 20)`` in [0, 1] onto the articulation limits; build a full DOF vector."""
    lo, hi = cv.DOF_LOWER[cv.ARTICULATION], cv.DOF_UPPER[cv.ARTICULATION]
    dofs = np.zeros(unit.shape[:-1] + (cv.N_DOF,))
    dofs[..., cv.ARTICULATION] = lo + unit * (hi - lo)
    if translation is not None:
        dofs[..., cv.GLOBAL_TRANSLATION] = translation
    if rotvec is not None:
        dofs[..., cv.GLOBAL_ROTATION] = rotvec
    return dofs


unit_poses = hnp.arrays(float, (4, len(cv.ARTICULATION)), elements=st.floats(0.0, 1.0))
translations = hnp.arrays(float, 3, elements=st.floats(-1000.0, 1000.0))
# Rotation vectors with angle below pi (one rotation, one representation).
rotvecs = hnp.arrays(float, 3, elements=st.floats(-1.8, 1.8))
sides = st.sampled_from(cv.SIDES)
hand_lengths = st.floats(150.0, 220.0)
hand_breadths = st.floats(65.0, 105.0)
