"""``handfusion evaluate``: register with :func:`add_commands`."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..arguments import EXIT_INPUT_ERROR


def _cmd_evaluate(args) -> int:
    from ..io.recording import RecordingError
    from .sessions import (
        default_benchmark, evaluate_recording, format_calibration, format_summary, session_paths, summarise, write_json,
    )  # fmt: skip

    try:
        if args.target is None:
            print(f"simulating the default benchmark into {args.benchmark_dir} (reused when already there)")
            paths = default_benchmark(args.benchmark_dir, progress=not args.quiet)
        else:
            paths = session_paths(args.target)
        results = []
        for path in paths:
            start = time.perf_counter()
            result = evaluate_recording(path, progress=not args.quiet)
            duration = float(result.track.timestamps[-1] - result.track.timestamps[0]) if len(result.track) else 0.0
            print(f"{path.name}: {len(result.track)} ticks ({duration:.0f} s) tracked in {time.perf_counter() - start:.1f} s",
                  flush=True)  # fmt: skip
            results.append(result)
    except (FileNotFoundError, RecordingError, ValueError, KeyError) as exc:
        print(f"handfusion evaluate: error: {exc}", file=sys.stderr)
        return EXIT_INPUT_ERROR
    summary = summarise(results)
    print()
    print(format_summary(summary))
    print("self-calibration against the simulated users:")
    print(format_calibration(summary))
    if args.json:
        print(f"wrote {write_json(summary, args.json)}")
    if args.report:
        from .report import write_report
        from .sessions import report_sessions

        index = write_report(args.report, report_sessions(results), summary)
        print(f"report: open {Path(index).resolve()} in a browser")
    return 0


def add_commands(subparsers) -> None:
    """Register ``evaluate`` on an argparse ``subparsers``."""
    p = subparsers.add_parser("evaluate", help="depth, glove, glove+IMU and fused poses against a simulated session's truth")
    p.add_argument("target", nargs="?", help="a simulated session (.mcap) or a folder of them (default: the default benchmark)")
    p.add_argument("--json", help="write the per-scenario comparison here")
    p.add_argument("--report", help="folder for figures and an HTML summary")
    p.add_argument("--benchmark-dir", default="benchmark_sessions", help="where the default benchmark's sessions are kept")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(run=_cmd_evaluate)
