"""The batch runner: a whole recording pushed through a :class:`~.tracker.Tracker` in time order."""

from __future__ import annotations

import numpy as np

from ..io.recording.reader import Recording, read_recording
from ..memory import release_freed_memory
from ..wearable import SEGMENTS
from .options import TrackerOptions
from .poses import FusedTrack
from .tracker import Tracker

#: Fused poses of a recording stacked into arrays this many at a time (10 s at 60 Hz).
_BLOCK_TICKS = 600
#: The IMUs' samples go in as chunks reaching this share of a stale time past the next glove or depth sample.
_IMU_LEAD_SHARE = 0.9


def track_recording(
    recording, depth_poses=None, options: TrackerOptions = TrackerOptions(), progress: bool = False, **kwargs
) -> FusedTrack:
    """Track a whole recording (path or loaded): its samples pushed in time order through a :class:`Tracker`.

    ``depth_poses``: a :class:`~handfusion.sensors.depth.pose.DepthPoseSequence` of the
    recording's depth frames, estimated beforehand (e.g. reprocessing); else the frames are
    estimated here, and the track's ``depth_poses`` holds those estimates: given back as
    ``depth_poses``, they give the same poses without the network.  Extra keyword arguments go to
    :class:`Tracker`.
    """
    rec = recording if isinstance(recording, Recording) else read_recording(recording, on_disk=("depth",))
    tracker = Tracker.for_recording(rec, options=options, **kwargs)
    depth = rec.streams.get("depth")
    if depth_poses is not None and depth is not None:
        tracker.expect_depth_poses(depth.timestamps, depth_poses)  # derived a calibration interval at a time
    elif depth is not None:
        tracker.keep_depth_poses()
    imu = {s: rec[f"imu/{s}"] for s in SEGMENTS if f"imu/{s}" in rec.streams and len(rec.streams[f"imu/{s}"])}
    imu_done = dict.fromkeys(imu, 0)
    events = _events(rec)
    if progress:
        from tqdm import tqdm  # only where a progress bar is asked for

        events = tqdm(events, desc="track", unit="sample", leave=False, mininterval=0.5)
    poses, estimated, blocks = [], [], []
    # The IMUs' samples go in as chunks reaching 0.9 of a stale time past the event (the AHRS and
    # the checks run faster on arrays: nine samples a push).  A tick never reads IMU samples after
    # it (nor takes a filter as started before its start-up window was complete), and a lead under
    # a stale time lets a tick stop waiting for a silent glove or camera only when it is before this
    # event, so with all its samples in: the poses are the streaming ones.  (Not before the first
    # event: the first push sets the first tick.)
    lead_s = 0.0
    for kind, index, t in events:
        for segment, stream in imu.items():
            done = imu_done[segment]
            if done < len(stream.timestamps) and stream.timestamps[done] > t:
                continue  # this event's samples went in with an earlier chunk
            stop = int(np.searchsorted(stream.timestamps, t + lead_s, side="right"))
            if stop > done:
                sl = slice(imu_done[segment], stop)
                poses += tracker.push_imu(
                    segment, stream.timestamps[sl], stream["gyro"][sl], stream["accel"][sl], stream["mag"][sl]
                )
                imu_done[segment] = stop
        if kind == "glove":
            poses += tracker.push_glove(t, rec["glove"]["readings"][index])
        elif depth_poses is not None:
            poses += tracker.push_depth(t, pose=depth_poses.pose(index))
        else:
            poses += tracker.push_depth(t, depth["depth"][index])
            # The number of the frame the fusion took for it (estimated when its tick comes); a frame
            # dropped as late keeps the one before, which a re-run drops alike.
            estimated.append(tracker.depth_frames_taken - 1)
        lead_s = _IMU_LEAD_SHARE * options.timing.stale_s
        if len(poses) >= _BLOCK_TICKS:  # stacked as they come: pose objects cost more than their stacked numbers
            blocks.append(FusedTrack.from_poses(poses).lean())
            poses = []
            release_freed_memory(collect=False)  # the poses' and the ticks' freed heap
    for segment, stream in imu.items():
        sl = slice(imu_done[segment], None)
        if len(stream.timestamps[sl]):
            poses += tracker.push_imu(segment, stream.timestamps[sl], stream["gyro"][sl], stream["accel"][sl], stream["mag"][sl])
    poses += tracker.finish()
    issues = list(dict.fromkeys(tracker.issues + [i for f in tracker.filters.values() for i in f.issues]))
    depth_estimates = None
    if depth_poses is None and depth is not None:
        depth_estimates = tracker.kept_depth_poses(estimated)
    calibration = tracker.calibration_state()
    blocks.append(FusedTrack.from_poses(poses).lean())
    del poses, tracker  # the tracker's state goes before the blocks are joined (emptying ``blocks``)
    return FusedTrack.concatenate(blocks, issues, calibration, depth_estimates)


def _events(rec) -> list:
    """The glove and depth samples as ``(stream, index, t)`` in time order (ties: glove first)."""
    names = [n for n in ("glove", "depth") if n in rec.streams and len(rec.streams[n])]
    t_all = np.concatenate([np.asarray(rec.streams[n].timestamps, float) for n in names] or [np.zeros(0)])
    kind = np.concatenate([np.full(len(rec.streams[n]), k) for k, n in enumerate(names)] or [np.zeros(0, int)])
    index = np.concatenate([np.arange(len(rec.streams[n])) for n in names] or [np.zeros(0, int)])
    sort = np.lexsort((kind, t_all))
    return [(names[int(kind[i])], int(index[i]), float(t_all[i])) for i in sort]
