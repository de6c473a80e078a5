"""Depth estimates of recordings kept between evaluations, so a re-run after a change to the fusion
or the calibration skips the network (about half the tracking time on the default benchmark;
README, "How well it tracks").

An entry is the :class:`~handfusion.sensors.depth.pose.DepthPoseSequence` the tracker made of a
recording's frames, the network's joints before the model fit included (the glove calibration learns
from them).  It is found again only for the same recording file (path, size, modification
time), the same shipped depth network and estimator code, and the same lost-hand search
(``TrackerOptions.search_every``); anything else is a miss, and the frames are estimated afresh.
"""

from __future__ import annotations

import hashlib
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from .. import camera
from ..sensors.depth import estimator as depth_estimator
from ..sensors.depth.cascade import DEFAULT_CASCADE
from ..sensors.depth.pose import DepthPoseSequence
from ..sensors.depth.runtime import runtime_path, weights_file

_FIELDS = ("joints", "confidence", "hand_found", "timings_ms", "network_joints")
#: Raised when an entry's contents change meaning, so that an entry written before is a miss.
_FORMAT = 2


def default_folder() -> Path:
    """``$XDG_CACHE_HOME/handfusion/depth_poses`` (``~/.cache`` without it)."""
    root = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(root) / "handfusion" / "depth_poses"


@lru_cache(maxsize=1)
def _estimator_identity() -> str:
    """SHA-256 of the shipped models and the depth estimator's source: what makes its estimates."""
    h = hashlib.sha256()
    package = Path(depth_estimator.__file__).parent
    # The networks the tracker tries in turn, as it loads them: each runtime file (its refiner and
    # calibration) and ONNX export, whatever its .pt holds.
    shipped = [p for name in DEFAULT_CASCADE for p in (runtime_path(weights_file(name)), weights_file(name).with_suffix(".onnx"))]
    # The estimator's code, and the cameras it routes frames by (the cascade's order, the SR30x's intrinsics).
    for path in [*shipped, *sorted(package.glob("*.py")), Path(camera.__file__)]:
        h.update(path.name.encode())
        h.update(path.read_bytes() if path.exists() else b"missing")
    return h.hexdigest()


class DepthPoseCache:
    """Depth estimates of recordings in ``folder`` (one ``.npz`` each, written atomically)."""

    def __init__(self, folder=None):
        self.folder = Path(default_folder() if folder is None else folder)

    def path_for(self, recording, search_every: int) -> Path:
        """Where the estimates of ``recording`` (a file) would be kept."""
        recording = Path(recording).resolve()
        stat = recording.stat()
        key = hashlib.sha256(
            f"{recording}|{stat.st_size}|{stat.st_mtime_ns}|{search_every}|{_FORMAT}|{_estimator_identity()}".encode()
        )
        return self.folder / f"{recording.stem}-{key.hexdigest()[:20]}.npz"

    def get(self, recording, search_every: int) -> DepthPoseSequence | None:
        """The kept estimates, or None (none kept, or unreadable: then they are made again)."""
        path = self.path_for(recording, search_every)
        try:
            with np.load(path) as f:
                return DepthPoseSequence(**{k: np.array(f[k]) for k in _FIELDS})
        except (OSError, KeyError, ValueError):
            return None

    def put(self, recording, search_every: int, poses: DepthPoseSequence) -> Path | None:
        """Keep ``poses``; None where the folder cannot be written (the cache is only a speed-up)."""
        path = self.path_for(recording, search_every)
        tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "wb") as f:
                fields = {k: getattr(poses, k) for k in _FIELDS}
                if fields["network_joints"] is None:  # the joints are the network's
                    fields["network_joints"] = poses.joints
                np.savez(f, **fields)
            os.replace(tmp, path)
        except OSError:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:  # the folder itself could not be made
                pass
            return None
        return path
