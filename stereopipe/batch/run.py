"""``run_batch``: every row of a manifest through one engine, resumable, with a summary at the end."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from stereopipe.batch.manifest import ManifestRow, read_manifest
from stereopipe.config import ProcessConfig
from stereopipe.errors import InputError, OutputError

ENGINES = ("local", "ray")


def is_complete(out_dir: Path, row: ManifestRow, fingerprint: str | None) -> bool:
    """True when ``OUT/<name>`` holds a committed run with its report, recorded as made with
    ``fingerprint`` (the row's inputs as they are now and the batch's options)."""
    from stereopipe.batch.fingerprint import recorded
    from stereopipe.output_dir import committed_run

    folder = Path(out_dir) / row.name
    run = committed_run(folder)
    if fingerprint is None or run is None or not (run / "report.json").is_file():
        return False
    return recorded(folder) == fingerprint


def run_batch(
    manifest: str | Path,
    out_dir: str | Path,
    config: ProcessConfig | None = None,
    *,
    engine: str = "local",
    address: str | None = None,
    workers: int | None = None,
    redo: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Process every row of ``manifest`` into ``out_dir/<name>/`` as ``stereopipe process`` writes one pair.

    The manifest is read and checked first (:func:`~stereopipe.batch.manifest.read_manifest`: nothing is
    written for a bad one). ``out_dir`` is locked for the run; rows whose folder already holds a complete
    run made from the same inputs and options are skipped (unless ``redo``; :func:`is_complete`), so an
    interrupted batch resumes where it stopped, a finished one re-runs as a no-op, and rows whose inputs
    or options changed are processed again. Each row writes all-or-nothing; a failing row is reported and
    the others go on. ``out_dir/report.json`` gets the summary at the end.

    Args:
        engine: "local" (this process, rows one after another) or "ray" (:mod:`stereopipe.batch.ray_engine`).
        address: the Ray cluster's address (engine "ray").
        workers: Ray actors [default: the cluster's CPUs, or GPUs with ``--device cuda``].
        progress: ``progress(done, total)`` after each row.

    Returns:
        ``{"rows": [...], "total": n, "processed": n, "skipped": n, "failed": n, "total_s": s,
        "rows_per_second": r, "engine": ..., "workers": n, "manifest": ...}``; each row entry has its
        ``name``, ``line``, paths, ``status`` ("ok", "skipped", "failed") and ``error`` or results.

    Raises:
        InputError: a bad manifest, an unknown engine, every row failed (nothing new written), Ray missing.
        OutputError: ``out_dir`` unusable, locked by another run, holding a ``report.json`` or a row's name
            that stereopipe did not write there, or a row's name as an output of a ``process`` run.
    """
    from stereopipe.output_dir import OutputTransaction, is_output_link
    from stereopipe.outputs import write_json

    if engine not in ENGINES:
        raise InputError(f"unknown engine {engine!r} (known: {', '.join(ENGINES)})")
    config = config if config is not None else ProcessConfig()
    if config.gt is not None:
        raise InputError("--gt applies to a single pair, not a batch")
    rows = read_manifest(manifest)
    out = Path(out_dir)
    # locks OUT (one batch at a time writes here); a foreign report.json is refused before any row
    with OutputTransaction(out, names=("report.json",)) as staging:
        linked = [out / row.name for row in rows if is_output_link(out, row.name)]
        if linked:  # a row written there would go into that run's folder, removed by this batch's commit
            raise OutputError(f"{linked[0]} is an output of an earlier `stereopipe process` run into {out}, not a "
                              "batch row's folder; choose another output folder")
        entries: dict[str, dict[str, Any]] = {}
        todo = []
        from stereopipe.batch.fingerprint import current_fingerprint

        fingerprints = {row.name: current_fingerprint(row, config) for row in rows}
        for row in rows:
            if not redo and is_complete(out, row, fingerprints[row.name]):
                entries[row.name] = {"name": row.name, "line": row.line, "status": "skipped", "folder": row.name}
            else:
                todo.append(row)

        def on_result(entry: dict[str, Any]) -> None:
            entries[entry["name"]] = entry
            if progress is not None:
                progress(len(entries) - (len(rows) - len(todo)), len(todo))

        t0 = time.perf_counter()
        info: dict[str, Any] = {"workers": 0}
        if todo and engine == "local":
            from stereopipe.batch.local_engine import run_local

            info = run_local(todo, str(out.resolve()), config, on_result, fingerprints)
        elif todo:
            from stereopipe.batch.ray_engine import run_ray

            info = run_ray(todo, str(out.resolve()), config, on_result, address=address, workers=workers,
                           fingerprints=fingerprints)
        total_s = time.perf_counter() - t0
        ordered = [entries[row.name] for row in rows]
        counts = {s: sum(e["status"] == s for e in ordered) for s in ("ok", "skipped", "failed")}
        summary = {
            "manifest": str(manifest),
            "engine": engine,
            **info,
            "rows": ordered,
            "total": len(rows),
            "processed": counts["ok"],
            "skipped": counts["skipped"],
            "failed": counts["failed"],
            "total_s": total_s,
            "rows_per_second": counts["ok"] / total_s if todo and total_s > 0 else None,
        }
        if counts["failed"] and not counts["ok"] and not counts["skipped"]:
            failed = [e for e in ordered if e["status"] == "failed"]
            details = "; ".join(f"{e['name']}: {e['error']}" for e in failed[:3])
            raise InputError(f"every row of the batch failed ({details}{'; ...' if len(failed) > 3 else ''})")
        write_json(staging / "report.json", summary)
    return summary


__all__ = ["ENGINES", "is_complete", "run_batch"]
