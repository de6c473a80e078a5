"""A recording in words: :func:`describe`, the summary ``handfusion info`` prints.

Streams (samples, measured and nominal rate, duration, fields with dtype, shape and unit), the
session metadata abbreviated to a line each, and whether the file was whole.
"""

from __future__ import annotations

import json
import math

from .reader import Recording


def _abbreviate(value, width: int = 72) -> str:
    text = json.dumps(value, ensure_ascii=False) if not isinstance(value, str) else value
    return text if len(text) <= width else text[: width - 3] + "..."


def describe(recording: Recording) -> str:
    """A human summary: streams (samples, measured rate, duration, fields), metadata, completeness."""
    lines = [f"{recording.path}  (handfusion recording, schema version {recording.schema_version})", "streams:"]
    width = max((len(n) for n in recording.streams), default=0)
    for name, stream in recording.streams.items():
        rate = stream.rate_hz
        rate_text = f"{rate:8.2f} Hz" if math.isfinite(rate) else "     n/a Hz"
        lines.append(
            f"  {name:<{width}}  {len(stream):8d} samples  {rate_text}  {stream.duration_s:9.3f} s"
            f"  (nominal {stream.spec.rate_hz:g} Hz)"
        )
        fwidth = max(len(f) for f in stream.spec.fields)
        for fname, (dtype, shape) in stream.spec.fields.items():
            unit = stream.spec.units[fname]
            lines.append(f"      {fname:<{fwidth}}  {dtype:<7}  {str(shape):<12}  {unit or '-'}")
    lines.append("metadata:")
    if not recording.metadata:
        lines.append("  (none)")
    for key, value in recording.metadata.items():
        lines.append(f"  {key}: {_abbreviate(value)}")
    if recording.complete:
        lines.append("complete: yes")
    else:
        lines.append(f"complete: no (cut short — {recording.n_samples} samples kept)")
    return "\n".join(lines)
