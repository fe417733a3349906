"""Batch runs: every pair of a manifest CSV processed as ``stereopipe process`` would, on one engine.

- :mod:`stereopipe.batch.manifest`: the manifest (``calib,left,right[,name]``), read and checked up front;
- :mod:`stereopipe.batch.worker`: :class:`BatchWorker`, one pipeline built once, one row at a time;
- :mod:`stereopipe.batch.local_engine`: the rows in this process;
- :mod:`stereopipe.batch.ray_engine`: the rows on Ray actors (the ``ray`` extra);
- :mod:`stereopipe.batch.run`: :func:`run_batch`, resumable, with the summary;
- :mod:`stereopipe.batch.fingerprint`: what a row's outputs were made from (a resume skips only unchanged rows).

Layout of ``OUT``: ``OUT/<name>/`` per row, exactly what ``stereopipe process CALIB LEFT RIGHT -o OUT/<name>``
writes (an all-or-nothing output folder of its own), and ``OUT/report.json``, the batch's summary.

Example:
    >>> from stereopipe.batch import run_batch
    >>> summary = run_batch("pairs.csv", "out", engine="ray")   # doctest: +SKIP
"""

from __future__ import annotations

from stereopipe.batch.manifest import ManifestRow, read_manifest
from stereopipe.batch.run import ENGINES, run_batch
from stereopipe.batch.worker import BatchWorker

__all__ = ["ENGINES", "BatchWorker", "ManifestRow", "read_manifest", "run_batch"]
