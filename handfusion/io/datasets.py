"""The dataset folder format: independent pieces with a manifest (written by
:func:`handfusion.scale.store.build_dataset`, read here by whoever trains on them).

A dataset folder holds one file or shard folder per piece and ``manifest.json``: the format, the
kind, the settings every piece shares, and per piece its parameters (name, seed, ...) and, once
it is complete, its files with their sizes and SHA-256 digests.  A piece is written under a
``.partial`` name and renamed when whole, so anything at a final name is complete; the manifest
is replaced atomically as pieces finish.

A shard of arrays (:func:`write_arrays`) is a folder of ``FIELD.npy`` files, each
``(frames, ...)``: plain numpy, memory-mappable, readable without handfusion.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..errors import InputError

MANIFEST = "manifest.json"
FORMAT = "handfusion-dataset-v1"


def file_digest(path) -> str:
    """SHA-256 of a file's bytes, hex."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(functools.partial(f.read, 1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_entry(folder: Path, relative: str) -> dict:
    """``{"file", "bytes", "sha256"}`` of ``folder / relative``."""
    path = Path(folder) / relative
    return {"file": relative, "bytes": path.stat().st_size, "sha256": file_digest(path)}


def write_json_atomic(path, obj) -> Path:
    """Write ``obj`` as JSON to ``path`` through a temporary file and a rename (never half written)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1) + "\n")
    os.replace(tmp, path)
    return path


def write_arrays(folder, name: str, arrays: Mapping[str, np.ndarray]) -> dict:
    """Write one shard ``folder/name/FIELD.npy`` (under ``name.partial`` until whole); returns
    ``{field: {"file", "bytes", "sha256", "dtype", "shape"}}``."""
    folder = Path(folder)
    final, tmp = folder / name, folder / f"{name}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for field, values in arrays.items():
        np.save(tmp / f"{field}.npy", np.ascontiguousarray(values), allow_pickle=False)
    if final.exists():  # left by a run that died before its manifest said so; this one is the same
        shutil.rmtree(final)
    os.replace(tmp, final)
    return {
        field: {
            **file_entry(folder, f"{name}/{field}.npy"),
            "dtype": str(np.asarray(values).dtype),
            "shape": list(np.shape(values)),
        }
        for field, values in arrays.items()
    }


def read_arrays(folder, entry: dict, mmap: bool = True) -> dict[str, np.ndarray]:
    """The arrays of a manifest entry's shard, memory-mapped read-only by default."""
    folder = Path(folder)
    out = {}
    for field, f in entry["files"].items():
        path = folder / f["file"]
        try:
            a = np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f"{path}: cannot read this shard ({exc})") from None
        if list(a.shape) != f["shape"] or str(a.dtype) != f["dtype"]:
            raise InputError(f"{path}: shape {list(a.shape)} {a.dtype}, the manifest says {f['shape']} {f['dtype']}")
        out[field] = a
    return out


def read_manifest(folder) -> dict:
    """The manifest of a dataset folder; :class:`InputError` naming the file when it is missing or bad."""
    path = Path(folder) / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(
            f"{path}: no dataset manifest here (make one with simulate-dataset, depth-dataset or glove-dataset)"
        ) from None
    except (OSError, UnicodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a dataset manifest ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT or not isinstance(manifest.get("pieces"), list):
        raise InputError(f"{path}: not a {FORMAT} manifest")
    return manifest


def require_complete(folder, kind: str) -> dict:
    """The manifest of a complete dataset of ``kind``, else :class:`InputError` saying what is missing."""
    path = Path(folder) / MANIFEST
    manifest = read_manifest(folder)
    if manifest.get("kind") != kind:
        raise InputError(f"{path}: a dataset of {manifest.get('kind')}, not of {kind}")
    missing = [p["name"] for p in manifest["pieces"] if not p.get("files")]
    if missing:
        raise InputError(
            f"{path}: {len(missing)} pieces are not complete ({', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}); "
            "rerun the command that made it to finish them"
        )
    return manifest
