"""The local engine: the rows one after another in this process, with one :class:`BatchWorker`."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from stereopipe.batch.manifest import ManifestRow
from stereopipe.batch.worker import BatchWorker
from stereopipe.config import ProcessConfig


def run_local(rows: Sequence[ManifestRow], out_dir: str, config: ProcessConfig,
              on_result: Callable[[dict[str, Any]], None],
              fingerprints: Mapping[str, str | None] | None = None) -> dict[str, Any]:
    """Process ``rows`` into ``out_dir`` here; ``on_result`` gets each row's entry as it is done;
    ``fingerprints``: each row's by name (:meth:`BatchWorker.run`).

    Returns:
        ``{"workers": 1}`` (what the engine adds to the summary).

    Raises:
        the error that kept the pipeline from being built (weights that do not load, ...).
    """
    worker = BatchWorker(config)
    if worker.exception is not None:
        raise worker.exception
    for row in rows:
        on_result(worker.run(row, out_dir, (fingerprints or {}).get(row.name)))
    return {"workers": 1}


__all__ = ["run_local"]
