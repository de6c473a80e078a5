"""``handfusion demo``: what exists of the system, run end to end on the embedded default.

Part 1 reproduces the supplement's Table 1; part 2 simulates a session of the whole wearable (the
mixed scenario: visible and calibrating, then partly and fully occluded, out of view, holding an
object, and back); part 3 tracks it with the fusion tracker, prints every modality's accuracy per
period against the truth and writes the report folder.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .io.recording.reader import read_recording
from .sim.scenarios import PERIOD_KINDS
from .sim.session import SessionConfig, simulate_session


def run_demo(output, duration_s: float, seed: int, table1, figures=()) -> int:
    """Print the three parts of ``handfusion demo``; ``table1`` prints part 1; ``figures``:
    ``(file name, caption)`` of figures it drew into the report folder, listed in the report."""
    print("handfusion demo, part 1: the supplement's Table 1 reproduced on simulated hands")
    print("(fixed-plane vs dynamic-plane angle extraction from joints regressed off the finger planes)\n")
    table1()

    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "demo_session.mcap"
    print(f"\nhandfusion demo, part 2: a {duration_s:.0f} s simulated session of the wearable -> {path}")
    start = time.perf_counter()
    simulate_session(SessionConfig(duration_s=duration_s, seed=seed), path, progress=True)
    elapsed = time.perf_counter() - start
    rec = read_recording(path)
    truth, depth = rec["truth/depth"], rec["depth"]["depth"]
    period = truth["period"][:, 0]
    print(f"simulated and written in {elapsed:.1f} s ({duration_s / elapsed:.1f}x real time), {path.stat().st_size / 1e6:.1f} MB")
    for name, stream in rec.streams.items():
        print(f"  {name:<15}{len(stream):>6} samples at {stream.rate_hz:6.1f} Hz")
    print(f"\n  {'period':<17}{'frames':>7}{'joints visible':>16}{'depth pixels':>13}")
    for k, kind in enumerate(PERIOD_KINDS):
        sel = period == k
        if sel.any():
            pixels = (depth[sel] > 0).sum(axis=(1, 2)).mean()
            print(f"  {kind:<17}{sel.sum():>7}{truth['visibility'][sel].mean():>15.0%}{pixels:>13.0f}")
    glove = rec["glove"]["readings"]
    gyro = rec["imu/hand"]["gyro"]
    print(
        f"\n  glove: {glove.shape[1]} sensors, {glove.min():.1f}-{glove.max():.1f} pF; "
        f"hand IMU gyro RMS {np.degrees(np.sqrt((gyro**2).mean())):.1f} deg/s"
    )
    print(f"  inspect it with: handfusion info {path}")
    tracker_on_session(path, out, figures)
    return 0


def tracker_on_session(path, output: Path, figures=()) -> None:
    """Part 3: the fusion tracker on the demo session, scored per period and written up as a report."""
    from .eval.report import write_report
    from .eval.sessions import evaluate_recording, format_calibration, format_summary, report_sessions, summarise, write_json

    print("\nhandfusion demo, part 3: the fusion tracker on that session (depth network, glove, IMUs, online calibration)")
    start = time.perf_counter()
    result = evaluate_recording(path, progress=True)
    elapsed = time.perf_counter() - start
    span = float(result.track.timestamps[-1] - result.track.timestamps[0])
    print(
        f"  {len(result.track)} fused poses at 60 Hz over {span:.0f} s, tracked in {elapsed:.1f} s "
        f"({span / elapsed:.1f}x real time, depth network included)"
    )
    for issue in result.track.issues[:8]:
        print(f"  note: {issue}")
    summary = summarise([result])
    print(
        "\n  MPJPE (mm: absolute, root-relative, Procrustes-aligned), PCK AUC 0-50 mm, angle median and worst Table 2 joint median (rad):"
    )
    print("  " + format_summary(summary).replace("\n", "\n  "))
    print("  self-calibration against the simulated user: " + format_calibration(summary).split(": ", 1)[-1])
    write_json(summary, output / "demo_evaluation.json")
    index = write_report(output / "report", report_sessions([result]), summary, figures)
    print(f"  wrote {output / 'demo_evaluation.json'}")
    print(f"  report: open {Path(index).resolve()} in a browser")
