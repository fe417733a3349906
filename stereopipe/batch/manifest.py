"""The batch manifest: a CSV file with a header ``calib,left,right[,name]``, one stereo pair per row.

Paths may be absolute or relative to the manifest's folder. ``name`` is the row's output folder
(``OUT/<name>/``); without the column (or with an empty cell) it is the left image's stem. Every problem is
found before any work and named with its line: a missing header or column, an unknown column, a row with
too many or too few cells, an empty cell, a missing file, a name that is not one folder name or that two
rows share.

Example::

    calib,left,right,name
    rig.yaml,seq/L/000.png,seq/R/000.png,frame000
    /data/kitti/calib_cam_to_cam.txt,/data/kitti/0001_L.png,/data/kitti/0001_R.png,kitti0001
"""

from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass
from pathlib import Path

from stereopipe.errors import InputError
from stereopipe.sources.files import RESERVED_NAMES

REQUIRED_COLUMNS = ("calib", "left", "right")
COLUMNS = (*REQUIRED_COLUMNS, "name")
#: most bytes a manifest may hold (a million rows of long paths)
MAX_MANIFEST_BYTES = 512 << 20


@dataclass(frozen=True)
class ManifestRow:
    """One pair of a batch.

    Attributes:
        line: the row's line number in the manifest (the header is line 1), for messages.
        name: the output folder's name (``OUT/<name>/``).
        calib: the calibration file or folder (any format ``stereopipe process`` reads).
        left, right: the image files.
    """

    line: int
    name: str
    calib: Path
    left: Path
    right: Path


def _resolve(base: Path, cell: str) -> Path:
    p = Path(cell)
    return p if p.is_absolute() else base / p


def check_name(name: str) -> str | None:
    """Why ``name`` cannot be a row's output folder (None if it can)."""
    if name in (".", ".."):
        return "is not a folder name"
    if any(c in name for c in "/\\\0"):
        return "is not a single folder name (no '/', '\\' or NUL)"
    if name.startswith("."):
        return "is a hidden name (starts with '.')"
    if name in RESERVED_NAMES:
        return "is the name of one of the batch's own files"
    if len(os.fsencode(name)) > 255:
        return "is longer than 255 bytes"
    return None


def parse_manifest(text: str, path: str | os.PathLike, check_files: bool = True) -> list[ManifestRow]:
    """The rows of a manifest's text (module docstring); ``path`` names it and is the base of relative paths.

    Raises:
        InputError: the first problem, naming the manifest and the line.
    """
    where = str(path)
    base = Path(path).parent
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader, None)
        while header is not None and not any(cell.strip() for cell in header):
            header = next(reader, None)  # blank lines before the header
        if header is None:
            raise InputError(f"{where}: empty manifest: expected a header line 'calib,left,right[,name]'")
        columns = [cell.strip() for cell in header]
        header_line = reader.line_num
        unknown = [c for c in columns if c not in COLUMNS]
        missing = [c for c in REQUIRED_COLUMNS if c not in columns]
        if missing and set(columns) & set(COLUMNS) == set():
            raise InputError(f"{where}: line {header_line}: no header: expected 'calib,left,right[,name]' as the "
                             f"first line, got {','.join(columns)!r}")
        if unknown:
            raise InputError(f"{where}: line {header_line}: unknown column(s) {', '.join(map(repr, unknown))} "
                             f"(known: {', '.join(COLUMNS)})")
        if missing:
            raise InputError(f"{where}: line {header_line}: missing column(s) {', '.join(map(repr, missing))} "
                             "(the header is 'calib,left,right[,name]')")
        dupes = sorted({c for c in columns if columns.count(c) > 1})
        if dupes:
            raise InputError(f"{where}: line {header_line}: column(s) {', '.join(map(repr, dupes))} given twice")
        index = {c: columns.index(c) for c in columns}
        rows: list[ManifestRow] = []
        seen: dict[str, int] = {}
        for cells in reader:
            line = reader.line_num
            if not any(cell.strip() for cell in cells):
                continue  # blank line
            if len(cells) != len(columns):
                raise InputError(f"{where}: line {line}: {len(cells)} cell(s), expected {len(columns)} "
                                 f"({','.join(columns)})")
            values = {c: cells[i].strip() for c, i in index.items()}
            for c in REQUIRED_COLUMNS:
                if not values[c]:
                    raise InputError(f"{where}: line {line}: empty {c!r} cell")
            calib, left, right = (_resolve(base, values[c]) for c in REQUIRED_COLUMNS)
            name = values.get("name") or Path(values["left"]).stem
            why = check_name(name)
            if why is not None:
                origin = "name" if values.get("name") else "name (the left image's stem)"
                raise InputError(f"{where}: line {line}: the {origin} {name!r} {why}")
            if name in seen:
                hint = "" if values.get("name") else ": add a 'name' column to tell the rows apart"
                raise InputError(f"{where}: lines {seen[name]} and {line} both have the name {name!r}{hint}")
            seen[name] = line
            if check_files:
                if not calib.exists():
                    raise InputError(f"{where}: line {line}: calibration {values['calib']!r} not found ({calib})")
                for what in ("left", "right"):
                    p = left if what == "left" else right
                    if not p.is_file():
                        state = "is not a file" if p.exists() else "not found"
                        raise InputError(f"{where}: line {line}: {what} image {values[what]!r} {state} ({p})")
            rows.append(ManifestRow(line, name, calib, left, right))
    except csv.Error as exc:
        raise InputError(f"{where}: line {reader.line_num}: not valid CSV ({exc})") from None
    if not rows:
        raise InputError(f"{where}: no rows after the header: nothing to process")
    return rows


def read_manifest(path: str | os.PathLike, check_files: bool = True) -> list[ManifestRow]:
    """Read and check a manifest file (:func:`parse_manifest`); UTF-8, a byte-order mark allowed.

    Raises:
        InputError: not a readable regular file, not UTF-8, or any problem :func:`parse_manifest` finds.
    """
    from calib.errors import FileReadError
    from calib.image_file import read_file_bytes

    p = Path(path)
    try:
        raw = read_file_bytes(p, "a manifest", limit=MAX_MANIFEST_BYTES)
    except FileReadError as exc:
        raise InputError(str(exc).replace("no such file", "no such manifest file")) from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: not UTF-8 text (byte {exc.start}); save the manifest as UTF-8") from None
    return parse_manifest(text, p, check_files=check_files)


__all__ = ["COLUMNS", "ManifestRow", "check_name", "parse_manifest", "read_manifest"]
