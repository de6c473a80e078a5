"""A recording and its fused track in the rerun viewer (``rerun-sdk``), live or as an ``.rrd`` file.

What is logged, on the ``session_time`` timeline (seconds of the session):

- ``world``: the camera frame (x right, y down, z forward; rerun's ``RDF``), in metres as rerun
  expects; ``world/camera``: a pinhole from the recording's intrinsics, at the origin;
  ``world/camera/depth``: each depth frame (``meter``: depth units per metre, so rerun places its
  points in metres).
- ``world/mm``: a static scale of 0.001, so everything under it is logged in the project's
  millimetres: ``points`` (the depth frame back-projected, subsampled), the skeletons ``depth``
  (orange, red as its confidence drops), ``glove`` (green), ``fused`` (light to dark blue with its
  depth share) and ``truth`` (grey, simulated sessions only), each as ``bones`` (LineStrips3D)
  and ``joints`` (Points3D), coloured as the supplement's Fig. 2 (:mod:`.colours`).
- ``confidence/dofs``: the 28 DOFs' fused confidences, one named series each;
  ``confidence/joints``: the mean and least joint confidence; ``shares``: the depth, glove and
  IMU shares of the fused pose.

:func:`log_recording` logs a whole session (the track's series in one batch each);
:func:`log_pose` logs one live pose, :func:`log_depth_frame` one depth frame; :class:`RerunPoseLogger`
makes them a sink for a running tracker (poses and depth frames as they come); :func:`open_stream`
opens a recording stream to a file, a spawned viewer or a running one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from .. import conventions as cv
from ..fusion.poses import MODALITIES, FusedPose, FusedTrack
from ..hand.kinematics import forward_kinematics
from ..hand.model import HandModel, default_hand
from .colours import BONES, GLOVE_GREEN, TRUTH_GREY, depth_colour, fused_colour

TIMELINE = "session_time"
APPLICATION_ID = "handfusion"
MM = "world/mm"  # everything under it is in mm
POINT_COLOUR = np.array([0.75, 0.75, 0.8])
POINT_STEP = 4  # the point cloud back-projects every this many pixels per axis
# Negative radii are rerun's UI points: skeletons stay visible at any zoom.
_JOINT_RADIUS = -4.0
_BONE_RADIUS = -2.0


def _rgb8(colours) -> np.ndarray:
    return np.round(np.clip(np.asarray(colours, float), 0.0, 1.0) * 255).astype(np.uint8)


_POINT_RGB8 = _rgb8(POINT_COLOUR)


def open_stream(rrd=None, spawn: bool = False, connect: str | None = None, recording_id: str | None = None) -> rr.RecordingStream:
    """A rerun recording stream to ``rrd`` (a file), a spawned viewer (``spawn``) or a running
    viewer at ``connect`` (e.g. ``rerun+http://127.0.0.1:9876/proxy``); exactly one of them."""
    if sum(x is not None and x is not False for x in (rrd, connect)) + bool(spawn) != 1:
        raise ValueError("open_stream needs exactly one of rrd, spawn or connect")
    stream = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    if rrd is not None:
        stream.save(Path(rrd))
    elif spawn:
        stream.spawn()
    else:
        stream.connect_grpc(connect)
    return stream


def close_stream(stream: rr.RecordingStream) -> None:
    """Flush ``stream`` and end it (an ``.rrd`` file gets its footer, which rerun's readers need)."""
    stream.flush()
    stream.disconnect()


def log_setup(stream: rr.RecordingStream, intrinsics=None) -> None:
    """The static scene: camera-frame axes, the mm scale and (with ``intrinsics``) the pinhole."""
    stream.log("world", rr.ViewCoordinates.RDF, static=True)
    stream.log(MM, rr.Transform3D(scale=0.001), static=True)
    if intrinsics is not None:
        k = [[intrinsics.fx, 0.0, intrinsics.cx], [0.0, intrinsics.fy, intrinsics.cy], [0.0, 0.0, 1.0]]
        stream.log(
            "world/camera",
            rr.Pinhole(
                image_from_camera=k,
                resolution=[intrinsics.width, intrinsics.height],
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=0.25,
            ),
            static=True,
        )


def _log_series_names(stream: rr.RecordingStream) -> None:
    stream.log("confidence/dofs", rr.SeriesLines(names=list(cv.DOF_NAMES[: cv.N_DOF])), static=True)
    stream.log("confidence/joints", rr.SeriesLines(names=["mean", "least"]), static=True)
    stream.log("shares", rr.SeriesLines(names=list(MODALITIES)), static=True)


# --------------------------------------------------------------------------- skeleton colours per tick


def _skeleton_colours(name: str, n: int, depth_confidence=None, depth_share=None):
    """``(bone colours (n, 23, 3), joint colours (n, 21, 3))`` for ``n`` ticks of skeleton ``name``."""
    if name == "depth":
        conf = np.asarray(depth_confidence, float).reshape(n, cv.N_HD_JOINTS)
        # A bone is only as trustworthy as its less confident end.
        return depth_colour(conf[:, BONES].min(axis=-1)), depth_colour(conf)
    if name == "fused":
        colour = fused_colour(np.asarray(depth_share, float).reshape(n))[:, None]
        return np.repeat(colour, len(BONES), 1), np.repeat(colour, cv.N_HD_JOINTS, 1)
    base = GLOVE_GREEN if name == "glove" else TRUTH_GREY
    return np.broadcast_to(base, (n, len(BONES), 3)), np.broadcast_to(base, (n, cv.N_HD_JOINTS, 3))


def _send_skeletons(stream, name: str, timestamps, joints, bone_colours, joint_colours) -> None:
    """Skeletons of every tick in two batched calls; a tick without joints (NaN) shows none."""
    joints = np.asarray(joints, float)
    shown = np.isfinite(joints).all(axis=(1, 2))
    time = [rr.TimeColumn(TIMELINE, duration=np.asarray(timestamps, float))]
    joint_count = np.where(shown, cv.N_HD_JOINTS, 0)
    stream.send_columns(
        f"{MM}/{name}/joints",
        indexes=time,
        columns=rr.Points3D.columns(
            positions=joints[shown].reshape(-1, 3),
            colors=_rgb8(joint_colours)[shown].reshape(-1, 3),
            radii=np.full(int(joint_count.sum()), _JOINT_RADIUS, np.float32),
        ).partition(joint_count),
    )
    bone_count = np.where(shown, len(BONES), 0)
    strips = joints[shown][:, BONES].reshape(-1, 2, 3)
    stream.send_columns(
        f"{MM}/{name}/bones",
        indexes=time,
        columns=rr.LineStrips3D.columns(
            strips=list(strips),
            colors=_rgb8(bone_colours)[shown].reshape(-1, 3),
            radii=np.full(len(strips), _BONE_RADIUS, np.float32),
        ).partition(bone_count),
    )


def _glove_joints(dofs, methods: dict, model: HandModel) -> np.ndarray:
    """``(n, 21, 3)`` the glove's pose: on the IMU arm chain where it is calibrated, else the
    calibrated glove angles placed on the fused hand frame (a glove alone has no place in space)."""
    dofs = np.asarray(dofs, float)
    if "glove_imu" not in methods:
        return np.full(dofs.shape[:-1] + (cv.N_HD_JOINTS, 3), np.nan)
    on_chain = np.asarray(methods["glove_imu"][1], float)
    glove = np.array(dofs, float)
    glove[..., cv.ARTICULATION] = np.asarray(methods["glove_calibrated"][0], float)[..., cv.ARTICULATION]
    placed = forward_kinematics(np.nan_to_num(glove), model).joints
    placed = np.where(np.isfinite(glove[..., cv.ARTICULATION]).all(axis=-1)[..., None, None], placed, np.nan)
    return np.where(np.isfinite(on_chain).all(axis=(-1, -2))[..., None, None], on_chain, placed)


def _series(dof_confidence, joint_confidence, shares) -> dict[str, np.ndarray]:
    """``{entity: (n, k) values}`` of the scalar series (see the module docstring)."""
    joint_confidence = np.asarray(joint_confidence, float)
    return {
        "confidence/dofs": np.asarray(dof_confidence, float)[:, : cv.N_DOF],
        "confidence/joints": np.stack([joint_confidence.mean(axis=1), joint_confidence.min(axis=1)], axis=1),
        "shares": np.asarray(shares, float),
    }


def _send_series(stream, timestamps, dof_confidence, joint_confidence, shares) -> None:
    time = [rr.TimeColumn(TIMELINE, duration=np.asarray(timestamps, float))]
    for entity, values in _series(dof_confidence, joint_confidence, shares).items():
        n, k = values.shape
        stream.send_columns(entity, indexes=time, columns=rr.Scalars.columns(scalars=values.reshape(-1)).partition([k] * n))


def log_track(stream: rr.RecordingStream, track: FusedTrack, model: HandModel | None = None) -> None:
    """The fused track: its depth, glove and fused skeletons and its confidence and share series."""
    if len(track) == 0:
        return
    model = default_hand() if model is None else model
    n, t = len(track), track.timestamps
    skeletons = {"fused": (track.joints, {"depth_share": track.shares[:, 0]})}
    if "depth" in track.methods:
        skeletons["depth"] = (track.methods["depth"][1], {"depth_confidence": track.depth_confidence})
    skeletons["glove"] = (_glove_joints(track.dofs, track.methods, model), {})
    for name, (joints, colour_args) in skeletons.items():
        _send_skeletons(stream, name, t, joints, *_skeleton_colours(name, n, **colour_args))
    _log_series_names(stream)
    _send_series(stream, t, np.asarray(track.dof_confidence)[:, : cv.N_DOF], track.joint_confidence, track.shares)


def _point_grid(intrinsics, step: int):
    """``(rows, columns, x/z (h, w), y/z (h, w))`` of the subsampled pixel grid."""
    rows, cols = np.arange(0, intrinsics.height, step), np.arange(0, intrinsics.width, step)
    x_over_z, y_over_z = intrinsics.ray_slopes(cols, rows)
    return rows, cols, x_over_z[None, :], y_over_z[:, None]


def log_depth_frame(stream: rr.RecordingStream, timestamp: float, frame, intrinsics, grid=None) -> None:
    """One depth frame ``(H, W)`` in the camera's depth unit at ``timestamp`` s: the image and its
    points (back-projected on ``grid``, a :func:`_point_grid`; every ``POINT_STEP``-th pixel per axis by default)."""
    rows, cols, x_over_z, y_over_z = _point_grid(intrinsics, POINT_STEP) if grid is None else grid
    stream.set_time(TIMELINE, duration=float(timestamp))
    stream.log("world/camera/depth", rr.DepthImage(frame, meter=1000.0 / intrinsics.depth_unit_mm))  # units per metre
    z = np.asarray(frame)[np.ix_(rows, cols)] * intrinsics.depth_unit_mm
    points = np.stack([z * x_over_z, z * y_over_z, z], axis=-1)[z > 0]
    stream.log(f"{MM}/points", rr.Points3D(points, colors=_POINT_RGB8, radii=rr.Radius.ui_points(1.0)))


def log_recording(
    stream: rr.RecordingStream,
    recording,
    track: FusedTrack | None = None,
    every: int = 1,
    point_step: int = POINT_STEP,
    model: HandModel | None = None,
) -> int:
    """Log ``recording`` (a path or a loaded :class:`~handfusion.io.recording.Recording`) and, if
    given, its ``track``: every ``every``-th depth frame as an image and as a point cloud of every
    ``point_step``-th pixel per axis, the truth skeleton when there is one.  Returns the depth frames logged.
    """
    from ..camera import intrinsics_from_metadata
    from ..io.recording.reader import Recording, read_recording

    if every < 1 or point_step < 1:
        raise ValueError(f"every and point_step must be at least 1, got {every}, {point_step}")
    rec = recording if isinstance(recording, Recording) else read_recording(recording)
    intrinsics = intrinsics_from_metadata(rec.metadata) if "camera" in rec.metadata else None
    log_setup(stream, intrinsics)
    logged = 0
    if intrinsics is not None and "depth" in rec.streams and len(rec["depth"]):
        depth = rec["depth"]
        grid = _point_grid(intrinsics, point_step)
        for k in range(0, len(depth), every):  # one image per logged frame: rerun takes them one by one
            log_depth_frame(stream, float(depth.timestamps[k]), depth["depth"][k], intrinsics, grid)
            logged += 1
    if "truth/glove" in rec.streams and len(rec["truth/glove"]):
        truth = rec["truth/glove"]
        n = len(truth)
        _send_skeletons(stream, "truth", truth.timestamps, truth["joints"], *_skeleton_colours("truth", n))
    if track is not None:
        log_track(stream, track, model)
    return logged


# --------------------------------------------------------------------------- live


def log_pose(stream: rr.RecordingStream, pose: FusedPose, model: HandModel | None = None) -> None:
    """One live pose (a tick of a running tracker): the same entities as :func:`log_track`, logged
    one by one (:func:`log_track` batches a whole track, which is much cheaper per pose)."""
    model = default_hand() if model is None else model
    stream.set_time(TIMELINE, duration=float(pose.timestamp))
    methods = {k: (np.asarray(d)[None], np.asarray(j)[None]) for k, (d, j) in pose.methods.items()}
    skeletons = {"fused": (pose.joints, {"depth_share": pose.shares[:1]})}
    if "depth" in methods:
        skeletons["depth"] = (methods["depth"][1][0], {"depth_confidence": pose.depth_confidence})
    if "glove_imu" in methods:
        skeletons["glove"] = (_glove_joints(np.asarray(pose.dofs)[None], methods, model)[0], {})
    for name, (joints, colour_args) in skeletons.items():
        joints = np.asarray(joints, float)
        if not np.isfinite(joints).all():  # this modality has no pose now: show none
            stream.log(f"{MM}/{name}/joints", rr.Points3D(np.zeros((0, 3))))
            stream.log(f"{MM}/{name}/bones", rr.LineStrips3D(np.zeros((0, 2, 3))))
            continue
        bone_colours, joint_colours = _skeleton_colours(name, 1, **colour_args)
        stream.log(f"{MM}/{name}/joints", rr.Points3D(joints, colors=_rgb8(joint_colours[0]), radii=_JOINT_RADIUS))
        stream.log(f"{MM}/{name}/bones", rr.LineStrips3D(joints[BONES], colors=_rgb8(bone_colours[0]), radii=_BONE_RADIUS))
    series = _series(
        np.asarray(pose.dof_confidence)[None], np.asarray(pose.joint_confidence)[None], np.asarray(pose.shares)[None]
    )
    for entity, values in series.items():
        stream.log(entity, rr.Scalars(values[0]))


class RerunPoseLogger:
    """A pose sink logging a running tracker to rerun: each fused pose (``send``) and, from the
    raw samples (``send_samples``), the depth frames as image and point cloud, at most ``depth_hz``
    a second (a frame costs a few ms to log); ``start(metadata)`` takes the camera from the session.

    Args:
        target: an open :class:`rerun.RecordingStream`; a viewer URL (``rerun+http://...``) to
            connect to; a path, written as an ``.rrd`` file; or None: a spawned viewer.
        side: the hand (its default model places the glove's angles, see :func:`log_track`).
        model: the hand model instead of ``default_hand(side)``.  intrinsics: the depth camera, for
            the pinhole and the point cloud (else from the session metadata given to ``start``).
        depth_hz: depth frames logged per second of the session clock at most (0: none).
    """

    def __init__(self, target=None, side: str = "right", model: HandModel | None = None, intrinsics=None, depth_hz: float = 10.0):
        if not depth_hz >= 0:
            raise ValueError(f"depth_hz must be >= 0, got {depth_hz}")
        self.intrinsics, self.depth_hz, self._next_depth_s = intrinsics, float(depth_hz), -np.inf
        self._grid = None if intrinsics is None else _point_grid(intrinsics, POINT_STEP)
        if isinstance(target, rr.RecordingStream):
            self.stream = target
        elif target is None:
            self.stream = open_stream(spawn=True)
        elif str(target).startswith(("rerun://", "rerun+http://", "rerun+https://", "http://", "https://")):
            self.stream = open_stream(connect=str(target))
        else:
            self.stream = open_stream(rrd=target)
        self.model = default_hand(cv.check_side(side)) if model is None else model
        self.name = f"rerun:{target if target is not None else 'viewer'}"
        log_setup(self.stream, intrinsics)
        _log_series_names(self.stream)

    def start(self, metadata: dict) -> None:
        """The session's camera (if no ``intrinsics`` were given) for the pinhole and the points."""
        from ..camera import intrinsics_from_metadata

        if self.intrinsics is None and "camera" in metadata:
            self.intrinsics = intrinsics_from_metadata(metadata)
            self._grid = _point_grid(self.intrinsics, POINT_STEP)
            log_setup(self.stream, self.intrinsics)

    def send_samples(self, samples) -> None:
        """Log the depth frames among ``samples`` (:class:`~handfusion.devices.samples.Sample`), ``depth_hz`` at most."""
        if self.intrinsics is None or self.depth_hz == 0:
            return
        for sample in samples:
            if sample.stream == "depth" and sample.timestamp >= self._next_depth_s:
                log_depth_frame(self.stream, sample.timestamp, sample.fields["depth"], self.intrinsics, self._grid)
                self._next_depth_s = sample.timestamp + 1.0 / self.depth_hz

    def send(self, pose: FusedPose) -> None:
        log_pose(self.stream, pose, self.model)

    def close(self) -> None:
        close_stream(self.stream)
