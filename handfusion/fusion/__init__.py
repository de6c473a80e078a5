"""Fusion: glove, IMU and depth estimates merged into one hand pose per output tick.

* :mod:`.merge`: the per-frame rules (inverse-variance merges, the rigid palm fit).
* :mod:`.filters`: the One-Euro filter.
* :mod:`.poses`: :class:`~.poses.FusedPose` and :class:`~.poses.FusedTrack`, what the tracker emits.
* :mod:`.tracker`: :class:`~.tracker.Tracker` (streaming) and :func:`~.tracker.track_recording` (batch),
  with the self-calibration running inside.
* :mod:`.background`: the worker process the tracker's heavy calibration fits run in.
"""
