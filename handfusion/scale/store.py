"""Datasets on disk as independent pieces with a manifest, built by :func:`build_dataset`.

The folder's layout and its readers are :mod:`handfusion.io.datasets`; this module makes the
pieces (in-process or on a cluster, :func:`~.runner.run_pieces`) and keeps the manifest current as
they finish.  Any worker on a shared filesystem reads and writes the same layout.
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..errors import InputError
from ..io.datasets import FORMAT, MANIFEST, read_manifest, write_json_atomic
from .runner import PieceRun, PiecesFailed, run_pieces

#: The manifest is rewritten at most this often while pieces stream in (s), and at the end.
MANIFEST_INTERVAL_S = 1.0


@dataclass(frozen=True)
class Plan:
    """A dataset to build: its ``kind``, the ``config`` every piece shares (JSON) and the
    ``pieces``, each a JSON dict with a unique ``name`` and what sets it apart (seed, range, ...)."""

    kind: str
    config: dict
    pieces: tuple[dict, ...]


@dataclass(frozen=True)
class DatasetRun:
    """A built (or partly built) dataset: its folder, manifest and what :func:`run_pieces` did."""

    folder: Path
    manifest: dict
    run: PieceRun


def _as_json(value):
    return json.loads(json.dumps(value))


def _on_disk(folder: Path, entry: dict) -> bool:
    try:
        return all((folder / f["file"]).stat().st_size == f["bytes"] for f in entry["files"].values())
    except (OSError, KeyError, TypeError, AttributeError):
        return False


def build_dataset(
    folder,
    plan: Plan,
    make_piece: Callable,
    *,
    recover: Callable | None = None,
    scheduler=None,
    workers=None,
    retries: int = 2,
    progress: bool = True,
    desc: str = "pieces",
) -> DatasetRun:
    """Make every piece of ``plan`` in ``folder`` that is not complete there yet, and the manifest.

    ``make_piece(folder: str, config, piece) -> files`` (module-level: workers import it) writes
    one piece and returns its ``{role: {"file", "bytes", "sha256", ...}}``.  A piece is complete
    when the manifest lists its files with their sizes on disk, or, for one finished after the
    manifest was last written, when ``recover(folder, config, piece)`` returns its files.  A
    folder made with other settings is refused (:class:`InputError`).  Scheduling as in
    :func:`run_pieces`; on :class:`PiecesFailed` the manifest keeps every piece that finished.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    config, pieces = _as_json(plan.config), [_as_json(p) for p in plan.pieces]
    recorded = {}
    if (folder / MANIFEST).exists():
        old = read_manifest(folder)
        if old.get("kind") != plan.kind or old.get("config") != config:
            diff = [k for k in sorted(set(config) | set(old.get("config", {}))) if config.get(k) != old.get("config", {}).get(k)]
            raise InputError(
                f"{folder / MANIFEST}: this folder holds {old.get('kind')} made with other settings "
                f"({', '.join(diff) or 'kind'} differ); use another folder"
            )
        recorded = {p["name"]: p for p in old["pieces"] if p.get("files")}
    files: dict[str, dict] = {}

    def skip(name, piece):
        entry = recorded.get(name)
        if entry is not None and {k: v for k, v in entry.items() if k != "files"} == piece and _on_disk(folder, entry):
            return entry["files"]
        return recover(folder, config, piece) if recover is not None else None

    last = [0.0]

    def manifest(final: bool = False) -> dict:
        entries = [{**p, "files": files.get(p["name"])} for p in pieces]
        m = {
            "format": FORMAT,
            "kind": plan.kind,
            "handfusion_version": __version__,
            "config": config,
            "pieces": entries,
            "complete": all(e["files"] for e in entries),
        }
        if final or time.monotonic() - last[0] >= MANIFEST_INTERVAL_S:
            write_json_atomic(folder / MANIFEST, m)
            last[0] = time.monotonic()
        return m

    def on_result(name, result):
        files[name] = result
        manifest()

    make = functools.partial(make_piece, str(folder), config)
    by_name = {p["name"]: p for p in pieces}
    try:
        run = run_pieces(
            by_name,
            make,
            scheduler=scheduler,
            workers=workers,
            retries=retries,
            progress=progress,
            skip=skip,
            on_result=on_result,
            desc=desc,
        )
    except PiecesFailed as exc:
        files.update(exc.run.results)
        manifest(final=True)
        raise
    except BaseException:
        manifest(final=True)  # interrupted: what finished stays recorded
        raise
    files.update(run.results)
    return DatasetRun(folder, manifest(final=True), run)
