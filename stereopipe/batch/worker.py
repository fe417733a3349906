"""A batch worker: one pipeline, built once, that processes manifest rows as ``stereopipe process`` would.

The same class runs in this process (the local engine) and as a Ray actor (:mod:`stereopipe.batch.ray_engine`),
so every engine writes a row the same way: :func:`stereopipe.run.process_pairs` for the one pair, into
``OUT/<name>/`` with its own output transaction (all-or-nothing; a committed run there is what makes the row
complete, with the fingerprint recorded after it: :mod:`stereopipe.batch.fingerprint`), with the worker's
pipeline (its rectification maps, matcher and network reused from row to row).
"""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path
from typing import Any

from stereopipe.batch.manifest import ManifestRow
from stereopipe.config import ProcessConfig

#: fields of a processed frame's summary copied into the row's entry of the batch summary
ROW_FIELDS = ("method", "valid_fraction", "filled_fraction", "median_depth_m", "cloud_points", "warnings")


def row_entry(row: ManifestRow) -> dict[str, Any]:
    """The row's fields in the batch summary (before its result)."""
    return {"name": row.name, "line": row.line, "calib": str(row.calib), "left": str(row.left),
            "right": str(row.right)}


def error_text(exc: BaseException) -> str:
    """What a failed row's entry says: the message of a user error, type and message of anything else."""
    from stereopipe.run import is_user_error

    return str(exc) if is_user_error(exc) else f"{type(exc).__name__}: {exc}"


class BatchWorker:
    """Processes rows with one pipeline built from ``config`` (networks loaded once, maps cached).

    Building the pipeline can fail (weights that do not load, a device that is not there): the error is
    kept and :meth:`ready` reports it, so that a Ray actor reports it as a message rather than dying.
    """

    def __init__(self, config: ProcessConfig) -> None:
        from stereopipe.pipeline import Pipeline

        self.config = config
        self.where = f"{socket.gethostname()}:{os.getpid()}"
        self.pipeline: Pipeline | None = None
        self.exception: Exception | None = None  # why the pipeline could not be built
        try:
            self.pipeline = Pipeline.from_config(config.pipeline)
        except Exception as exc:  # reported by ready()
            self.exception = exc

    def ready(self) -> tuple[bool, str] | None:
        """None when the pipeline was built, else ``(is_user_error, message)`` (plain data: it crosses
        process boundaries where the exception itself might not)."""
        from stereopipe.run import is_user_error

        if self.exception is None:
            return None
        return is_user_error(self.exception), error_text(self.exception)

    def run(self, row: ManifestRow, out_dir: str, fingerprint: str | None = None) -> dict[str, Any]:
        """Process one row into ``out_dir/<row.name>``; returns its entry for the batch summary (status
        "ok" with the frame's method, fractions, depth, cloud size and warnings, or "failed" with the
        error). A failing row writes nothing (its output transaction). ``fingerprint``: what
        :func:`~stereopipe.batch.fingerprint.row_fingerprint` gave before the row started (default: computed
        here), recorded with the row's committed run."""
        from stereopipe.batch.fingerprint import current_fingerprint, record
        from stereopipe.run import process_pairs

        entry = {**row_entry(row), "folder": row.name, "worker": self.where}
        folder = Path(out_dir) / row.name
        t0 = time.perf_counter()
        try:
            if self.pipeline is None:
                raise self.exception or RuntimeError("the worker has no pipeline")
            if fingerprint is None:  # of the inputs before they are read
                fingerprint = current_fingerprint(row, self.config)
            summary = process_pairs(row.calib, [(row.left, row.right)], folder, self.config, pipeline=self.pipeline)
            frame = summary["frames"][0]
            entry.update({"status": "ok", **{k: frame.get(k) for k in ROW_FIELDS}})
            try:
                if fingerprint is None:
                    raise FileNotFoundError("an input was missing when the row started")
                record(folder, fingerprint)
            except OSError as exc:  # the outputs stand; a resumed batch processes the row again
                warning = f"cannot record the row's fingerprint ({exc}); a resumed batch processes it again"
                entry["warnings"] = [*(entry.get("warnings") or []), warning]
        except Exception as exc:  # one broken row must not stop the batch; reported in the summary
            entry.update({"status": "failed", "folder": None, "error": error_text(exc)})
        entry["seconds"] = time.perf_counter() - t0
        return entry


__all__ = ["BatchWorker", "ROW_FIELDS", "error_text", "row_entry"]
