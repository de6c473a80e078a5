"""``handfusion record``, ``track`` and ``replay``: register with :func:`add_commands`."""

from __future__ import annotations

import os
import time

from ..arguments import host_port, positive_float, positive_int
from ..errors import InputError

_OUTPUT_HELP = {
    "osc": "send each fused pose over OSC/UDP to HOST:PORT (PORT alone: 127.0.0.1)",
    "websocket": "serve each fused pose as JSON over WebSocket on HOST:PORT (PORT alone: 127.0.0.1)",
    "csv": "write one row per fused pose to this CSV",
    "bvh": "write the fused poses as a BVH animation here at the end",
    "rerun": "log depth, poses, confidences and shares to this .rrd file (or 'spawn' for a live viewer)",
}


#: A device's samples or a recording's metadata the pipeline cannot use raise ValueError: bad input.
_INPUT_ERRORS = (ValueError,)


def _open_sources(specs, args):
    from ..devices.specs import open_sources

    return open_sources(specs)


def _open_sinks(args) -> tuple[list, list]:
    """The streaming sinks (given every pose as it is fused) and the end-of-run writers."""
    sinks, at_end = [], []
    if args.osc:
        from ..sinks.osc import OscPoseSender

        sinks.append(OscPoseSender(*args.osc, side=args.hand))
    if args.websocket:
        from ..sinks.websocket import WebSocketPoseServer

        server = WebSocketPoseServer(
            *args.websocket,
            side=args.hand,
            origins=args.websocket_origin or (),
            token=args.websocket_token,
            max_clients=args.websocket_max_clients,
        )
        print(f"serving fused poses on ws://{server.host}:{server.port}", flush=True)
        sinks.append(server)
    if args.csv:
        from ..sinks.files import CsvPoseWriter

        sinks.append(CsvPoseWriter(args.csv))
    if args.rerun:
        from ..viz.rerun_viewer import RerunPoseLogger

        sinks.append(RerunPoseLogger(None if args.rerun == "spawn" else args.rerun, side=args.hand))
    if args.bvh:
        at_end.append(("bvh", args.bvh))
    return sinks, at_end


class _Screen:
    """One status line a second: time, modality shares, mean confidence, wrist position."""

    def __init__(self, quiet: bool):
        self.quiet, self.next = quiet, 0.0

    def __call__(self, pose) -> None:
        if self.quiet or pose.timestamp < self.next:
            return
        self.next = pose.timestamp + 1.0
        d, g, i = pose.shares
        w = pose.joints[0]
        print(
            f"t {pose.timestamp:7.2f} s  depth {d:4.0%} glove {g:4.0%} imu {i:4.0%}  "
            f"confidence {pose.joint_confidence.mean():.2f}  wrist ({w[0]:6.1f}, {w[1]:6.1f}, {w[2]:6.1f}) mm",
            flush=True,
        )


def _run(sources, args, make_tracker, record_path=None) -> int:
    from .pipeline import Pipeline

    sinks, at_end = _open_sinks(args) if make_tracker else ([], [])
    poses = []
    screen = _Screen(getattr(args, "quiet", False))

    def on_pose(pose):
        screen(pose)
        if at_end:
            poses.append(pose)

    pipeline = Pipeline(sources, make_tracker=make_tracker, sinks=sinks, record_path=record_path, side=args.hand)

    def on_second(t, counts):
        if make_tracker is None and not getattr(args, "quiet", False):  # recording only: say what is on disk
            print(f"t {t:7.1f} s  " + "  ".join(f"{k} {v}" for k, v in counts.items()), flush=True)

    summary = pipeline.run(duration_s=args.duration, on_pose=on_pose, on_second=on_second)
    for kind, path in at_end:
        if kind == "bvh" and poses:
            from ..fusion.poses import FusedTrack
            from ..sinks.files import track_model, write_bvh

            track = FusedTrack.from_poses(poses, calibration=summary.calibration)
            write_bvh(track, path, track_model(track, args.hand))
            print(f"wrote {path} (the hand as calibrated)")
    print(summary.format())
    return 0


def _tracker_factory(args):
    from ..fusion.tracker import Tracker
    from ..sensors.depth.cascade import DepthPoseCascade

    # Loaded before the devices start: loading on the first frame stalls the stream for a second or two.
    estimator = DepthPoseCascade.default()
    return lambda metadata, rates: Tracker.from_metadata(metadata, rates_hz=rates, depth_estimator=estimator)


def _cmd_record(args) -> int:
    sources = _open_sources(args.source, args)
    print(f"recording {', '.join(s.name for s in sources)} -> {args.output} (Ctrl-C stops)", flush=True)
    return _run(sources, args, None, record_path=args.output)


def _cmd_track(args) -> int:
    from .replay import RecordingSource

    if bool(args.session) == bool(args.source):
        raise InputError("give either a SESSION recording or --source devices")
    if args.session:
        sources = [RecordingSource(args.session)]
        args.hand = sources[0].metadata.get("user", {}).get("side", args.hand)
    else:
        sources = _open_sources(args.source, args)
    return _run(sources, args, _tracker_factory(args), record_path=args.record)


def _cmd_replay(args) -> int:
    from .replay import RecordingSource

    source = RecordingSource(args.session, realtime=args.realtime or args.speed is not None, speed=args.speed or 1.0)
    args.hand = source.metadata.get("user", {}).get("side", args.hand)
    start = time.perf_counter()
    code = _run([source], args, _tracker_factory(args))
    print(f"replayed {source.span_s:.1f} s of recording in {time.perf_counter() - start:.1f} s")
    return code


def _add_outputs(p) -> None:
    p.add_argument("--osc", type=host_port, metavar="HOST:PORT", help=_OUTPUT_HELP["osc"])
    p.add_argument("--websocket", type=host_port, metavar="HOST:PORT", help=_OUTPUT_HELP["websocket"])
    p.add_argument(
        "--websocket-origin",
        "--allow-origin",
        action="append",
        metavar="ORIGIN",
        help="also serve browser pages of this origin (e.g. https://app.example.org, or null for file:// "
        "pages; repeatable); pages on this machine and clients that are not browsers always are",
    )
    p.add_argument(
        "--websocket-token",
        metavar="TOKEN",
        default=os.environ.get("HANDFUSION_WEBSOCKET_TOKEN") or None,
        help="serve only clients that present this token (ws://HOST:PORT/?token=TOKEN or Authorization: Bearer "
        "TOKEN; default: $HANDFUSION_WEBSOCKET_TOKEN, else none)",
    )
    p.add_argument(
        "--websocket-max-clients", type=positive_int, default=16, metavar="N", help="serve at most N clients at once (default 16)"
    )
    p.add_argument("--csv", metavar="OUT.csv", help=_OUTPUT_HELP["csv"])
    p.add_argument("--bvh", metavar="OUT.bvh", help=_OUTPUT_HELP["bvh"])
    p.add_argument("--rerun", metavar="OUT.rrd|spawn", help=_OUTPUT_HELP["rerun"])
    p.add_argument("--quiet", action="store_true", help="no status line")


def add_commands(subparsers) -> None:
    """Register ``record``, ``track`` and ``replay`` on an argparse ``subparsers``."""
    source_help = (
        "a device: glove=serial:PATH[@BAUD], glove=osc:[HOST:]PORT, imu=serial:PATH[@BAUD], "
        "depth=realsense[:SERIAL], or STREAM=emulate:SESSION.mcap (repeat for each device)"
    )
    p = subparsers.add_parser("record", help="record live devices to a crash-safe session file")
    p.add_argument("-s", "--source", action="append", required=True, metavar="SPEC", help=source_help)
    p.add_argument("-o", "--output", required=True, help="recording to write (.mcap)")
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds (default: Ctrl-C)")
    p.add_argument("--hand", choices=("right", "left"), default="right", help="the hand wearing the glove")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(run=_cmd_record, input_errors=_INPUT_ERRORS)

    p = subparsers.add_parser("track", help="track live devices or a recording: fused poses to screen, files and streams")
    p.add_argument("session", nargs="?", help="a recording to track (instead of --source devices)")
    p.add_argument("-s", "--source", action="append", metavar="SPEC", help=source_help)
    p.add_argument("--record", metavar="OUT.mcap", help="also record the devices' streams here")
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds")
    p.add_argument("--hand", choices=("right", "left"), default="right", help="the hand wearing the glove")
    _add_outputs(p)
    p.set_defaults(run=_cmd_track, input_errors=_INPUT_ERRORS)

    p = subparsers.add_parser("replay", help="a recording through the tracker, as fast as it goes or in real time")
    p.add_argument("session", help="the recording (.mcap)")
    p.add_argument("--realtime", action="store_true", help="pace the samples as they were recorded")
    p.add_argument("--speed", type=positive_float, help="pace at this multiple of real time (implies --realtime)")
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds of the session clock")
    p.set_defaults(hand="right")
    _add_outputs(p)
    p.set_defaults(run=_cmd_replay, input_errors=_INPUT_ERRORS)
