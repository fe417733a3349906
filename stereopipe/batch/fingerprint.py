"""A row's fingerprint: what its outputs were made from, so that a resumed batch skips only rows whose inputs
and options are unchanged.

The fingerprint is a SHA-256 over the row's input files (resolved path, size and modification time in ns;
a calibration folder: each file in it; a calibration file: also its partner file, e.g. ``right.yaml`` or
``extrinsics.yml``; weights files the options name) and a canonical JSON dump of the options that change
the outputs (every configuration field but ``overlap`` and ``max_pixels``). File metadata rather than
content: a resume check reads no image (a large batch on a shared file system stays instant), as
``make`` and ``rsync`` judge files; ``--redo`` covers an edit that keeps both size and time.

It is recorded, with the run it belongs to, in ``OUT/<name>/.stereopipe/batch-row.json`` after the row's
run is committed; a committed run without a matching record (an older batch, ``stereopipe process``, a kill
between the commit and the record) is not complete.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import Any

from stereopipe.batch.manifest import ManifestRow
from stereopipe.config import ProcessConfig

#: the record's file in a row folder's ``.stereopipe``
RECORD = "batch-row.json"
#: bump when what goes into the fingerprint changes (older records then no longer match)
VERSION = 1
#: configuration fields that do not change a row's outputs
NEUTRAL_FIELDS = ("overlap", "max_pixels")


def options_dump(config: ProcessConfig) -> str:
    """Canonical JSON of the options that change a row's outputs."""
    data: dict[str, Any] = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)
                            if f.name not in (*NEUTRAL_FIELDS, "pipeline")}
    data["stages"] = [{stage.stage: stage.to_dict()} for stage in config.pipeline.stages]
    return json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)


def _stat(path: Path) -> list[Any]:
    p = path.resolve()
    st = p.stat()
    return [str(p), st.st_size, st.st_mtime_ns]


def _calibration_files(calib: Path) -> list[Path]:
    """The files a calibration path reads: a folder's files, or the file and its partner."""
    if calib.is_dir():
        return sorted(p for p in calib.iterdir() if p.is_file())
    files = [calib]
    with contextlib.suppress(Exception):  # the reader reports a broken pair itself
        from calib.formats import opencv

        partner = opencv.partner_path(calib)
        if partner is not None:
            files.append(partner)
    with contextlib.suppress(Exception):
        from calib.formats import ros

        files.extend(p for p in ros.pair_paths(calib) if p != calib)
    return files


def _weights_files(config: ProcessConfig) -> list[Path]:
    paths = []
    for stage in config.pipeline.stages:
        for name in ("weights", "fusion_weights"):
            value = getattr(stage, name, None)
            if value:
                paths.append(Path(value))
    return paths


def row_fingerprint(row: ManifestRow, config: ProcessConfig) -> str:
    """The row's fingerprint (module docstring).

    Raises:
        OSError: an input cannot be found or read (the row is then not complete).
    """
    inputs = [_stat(p) for p in _calibration_files(row.calib)]
    inputs += [_stat(row.left), _stat(row.right)]
    weights = [_stat(p) if p.exists() else [str(p), None, None] for p in _weights_files(config)]
    text = json.dumps({"version": VERSION, "inputs": inputs, "weights": weights, "options": options_dump(config)},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def current_fingerprint(row: ManifestRow, config: ProcessConfig) -> str | None:
    """:func:`row_fingerprint` now; None when an input is missing (the row then runs and says which)."""
    try:
        return row_fingerprint(row, config)
    except OSError:
        return None


def record(folder: Path, fingerprint: str) -> None:
    """Record ``fingerprint`` for the run committed in ``folder`` (atomically)."""
    from stereopipe.output_dir import META, committed_run

    run = committed_run(folder)
    if run is None:
        raise FileNotFoundError(f"{folder}: no committed run")
    path = folder / META / RECORD
    tmp = path.with_name(f"{RECORD}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump({"run": run.name, "fingerprint": fingerprint}, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def recorded(folder: Path) -> str | None:
    """The fingerprint recorded for the run committed in ``folder``; None without one (or for another run)."""
    from stereopipe.output_dir import META, committed_run

    run = committed_run(folder)
    if run is None:
        return None
    try:
        data = json.loads((folder / META / RECORD).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("run") != run.name or not isinstance(data.get("fingerprint"), str):
        return None
    return data["fingerprint"]


__all__ = ["NEUTRAL_FIELDS", "RECORD", "current_fingerprint", "options_dump", "record", "recorded",
           "row_fingerprint"]
