"""Text rows for the ASCII formats (PLY, PCD, XYZ, OBJ)."""

from __future__ import annotations

from typing import IO

import numpy as np

#: a float32 in text: 9 significant digits read back as the same float32
FLOAT = "%.9g"
INT = "%d"
_CHUNK = 65536


def write_rows(fh: IO[bytes], columns: list[np.ndarray], formats: list[str], prefix: str = "",
               line: str | None = None) -> None:
    """One text line per row: ``prefix`` then the values of the N x c ``columns`` side by side.

    Args:
        fh: binary file.
        columns: arrays of N rows each (N or N x c).
        formats: one printf format per column (:data:`FLOAT`, :data:`INT`).
        prefix: text at the start of each line (``"v "`` in OBJ).
        line: the whole printf format of a line instead (``formats`` and ``prefix`` then unused).
    """
    if not columns or not len(columns[0]):
        return
    blocks = [np.asarray(c).reshape(len(c), -1) for c in columns]
    table = np.concatenate([b.astype(np.float64) for b in blocks], axis=1)
    if line is None:
        line = prefix + " ".join(f for b, f in zip(blocks, formats, strict=True) for _ in range(b.shape[1]))
    line += "\n"
    for start in range(0, len(table), _CHUNK):  # one % per chunk of lines: twice as fast as np.savetxt
        chunk = table[start : start + _CHUNK]
        fh.write((line * len(chunk) % tuple(chunk.ravel().tolist())).encode("ascii"))
