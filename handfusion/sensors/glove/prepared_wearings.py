"""Prepared glove wearings (``glove-dataset``) read back for ``train-glove --data``.

A folder of the dataset format (:mod:`handfusion.io.datasets`) of kind :data:`KIND`, one piece
per simulated user and wearing, each shard ``readings (n, S)`` float32 pF and ``angles (n, 20)``
float64 rad.
"""

from __future__ import annotations

import numpy as np

from ...io.datasets import read_arrays, require_complete

KIND = "glove wearings"


def load_wearings(folder) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """A complete ``glove-dataset`` folder as ``readings (N, S)`` pF, ``angles (N, 20)`` rad,
    ``group (N,)`` (one id per wearing, in manifest order) and a description of it."""
    manifest = require_complete(folder, KIND)
    pieces = manifest["pieces"]
    shards = [read_arrays(folder, p, mmap=False) for p in pieces]
    groups = np.concatenate([np.full(len(s["readings"]), k) for k, s in enumerate(shards)])
    users = sorted({p["user"] for p in pieces})
    c = manifest["config"]
    info = {
        "users": [users[0], users[-1]],
        "n_users": len(users),
        "wears_per_user": len(pieces) // len(users),
        "minutes_per_wear": c["minutes_per_wear"],
        "frames": int(len(groups)),
        "seed": c["seed"],
        "data": str(folder),
    }
    return np.concatenate([s["readings"] for s in shards]), np.concatenate([s["angles"] for s in shards]), groups, info
