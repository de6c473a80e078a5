"""Immutable numpy arrays for the project's frozen value objects (models, layouts, parameters)."""

from __future__ import annotations

import numpy as np


def frozen_array(a, dtype=float) -> np.ndarray:
    """A read-only copy of ``a`` as ``dtype``: a value object's arrays cannot change under it."""
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a
