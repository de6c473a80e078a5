"""``handfusion view`` (a session in the rerun viewer) and ``handfusion export-poses`` (CSV, BVH): register
them with :func:`add_commands`."""

from __future__ import annotations

import time

from ..arguments import positive_int
from ..errors import InputError


def _track(rec, name, quiet: bool):
    from ..fusion.batch import track_recording

    start = time.perf_counter()
    track = track_recording(rec, progress=not quiet)
    span = float(track.timestamps[-1] - track.timestamps[0]) if len(track) else 0.0
    print(f"{name}: {len(track)} ticks ({span:.1f} s) tracked in {time.perf_counter() - start:.1f} s", flush=True)
    return track


def _side(rec) -> str:
    meta = rec.metadata
    return (meta.get("user") or {}).get("side") or (meta.get("hand") or {}).get("side") or "right"


def _cmd_view(args) -> int:
    from ..io.recording.reader import read_recording
    from ..sinks.files import track_model

    rec = read_recording(args.session)
    track = None if args.no_track else _track(rec, args.session, args.quiet)
    from .rerun_viewer import close_stream, log_recording, open_stream

    try:
        stream = open_stream(rrd=args.rrd, spawn=not (args.rrd or args.connect), connect=args.connect)
    except Exception as exc:  # noqa: BLE001 - rerun raises its own types for a missing viewer or a bad URL
        where = args.rrd or args.connect or "a spawned viewer"
        raise InputError(f"cannot open {where}: {exc}") from None
    model = track_model(track, _side(rec)) if track is not None else None
    try:
        frames = log_recording(stream, rec, track, every=args.every, model=model)
        close_stream(stream)
    except (OSError, RuntimeError) as exc:  # rerun reports an unreachable viewer or an unwritable file so
        raise InputError(f"{args.rrd or args.connect or 'the viewer'}: {exc}") from None
    target = f"wrote {args.rrd} (open it with: rerun {args.rrd})" if args.rrd else f"sent to {args.connect or 'the viewer'}"
    print(f"{frames} depth frames{'' if track is None else f', {len(track)} fused ticks'}: {target}")
    return 0


def _cmd_export(args) -> int:
    from ..io.recording.reader import read_recording
    from ..sinks.files import track_model, write_bvh, write_csv

    if not (args.csv or args.bvh):
        raise InputError("give --csv OUT.csv and/or --bvh OUT.bvh")
    rec = read_recording(args.session)
    track = _track(rec, args.session, args.quiet)
    if len(track) == 0:
        raise InputError(f"{args.session}: the tracker produced no poses (no glove, IMU or depth samples?)")
    if args.csv:
        print(f"wrote {write_csv(track, args.csv)}: {len(track)} rows")
    if args.bvh:
        path = write_bvh(track, args.bvh, track_model(track, _side(rec)))
        print(f"wrote {path}: {len(track)} frames (positions mm, camera frame; rotations degrees)")
    return 0


def add_commands(subparsers) -> None:
    """Register ``view`` and ``export-poses`` on an argparse ``subparsers``."""
    p = subparsers.add_parser("view", help="a session (depth, point cloud, skeletons, confidences) in the rerun viewer")
    p.add_argument("session", help="recording (.mcap)")
    target = p.add_mutually_exclusive_group()
    target.add_argument("--rrd", metavar="OUT.rrd", help="write a rerun file instead of showing it")
    target.add_argument("--spawn", action="store_true", help="start a rerun viewer and show it there (the default)")
    target.add_argument("--connect", metavar="URL", help="send it to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    p.add_argument("--no-track", action="store_true", help="only the recording: no fused, depth or glove skeletons")
    p.add_argument(
        "--every", type=positive_int, default=1, help="log every N-th depth frame (default 1; the skeletons keep every tick)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    # A recording's metadata the tracker cannot use raises ValueError.
    p.set_defaults(run=_cmd_view, input_errors=(ValueError,))

    p = subparsers.add_parser("export-poses", help="track a session and write its fused poses as CSV and/or BVH")
    p.add_argument("session", help="recording (.mcap)")
    p.add_argument("--csv", metavar="OUT.csv", help="one row per tick: joints mm, DOFs, confidences, shares")
    p.add_argument("--bvh", metavar="OUT.bvh", help="the hand's animation for animation tools (mm, degrees)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_cmd_export, input_errors=(ValueError,))
