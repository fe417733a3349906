"""Load YAML / OpenCV FileStorage (YAML or XML) files into plain Python values for format detection.

OpenCV's YAML dialect (``%YAML:1.0`` or ``%YAML 1.2`` header, ``!!opencv-matrix`` maps with ``rows``,
``cols``, ``dt``, ``data``) is read with ``cv2.FileStorage`` where it works, else with PyYAML;
``!!opencv-matrix`` nodes become float64 ``np.ndarray`` of shape (rows, cols) either way.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from calib.errors import CalibrationError


def looks_like_filestorage(text: str) -> bool:
    """True for text written by OpenCV's FileStorage (YAML header, matrix tag or XML root)."""
    head = text.lstrip()[:200]
    return (
        head.startswith("%YAML")
        or "!!opencv-matrix" in text
        or "<opencv_storage>" in text
        or ('type_id="opencv-matrix"' in text)
    )


def looks_like_xml(text: str) -> bool:
    return text.lstrip().startswith("<?xml") or text.lstrip().startswith("<opencv_storage")


@functools.cache
def _opencv_yaml_loader() -> type:
    """A PyYAML safe loader subclass (libyaml's C parser when PyYAML has it: 2 MB in 1.9 s instead of 27 s)
    that understands OpenCV's matrix tags (PyYAML imported on first use)."""
    import yaml

    class OpenCVYamlLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # libyaml: ~10x faster
        def construct_mapping(self, node: Any, deep: bool = False) -> dict:
            """A key given twice is an error (PyYAML keeps the last one silently)."""
            seen: set[Any] = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                if not isinstance(key, str | int | float | bool):  # unhashable keys: PyYAML's own error
                    continue
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r}", key_node.start_mark)
                seen.add(key)
            return super().construct_mapping(node, deep=deep)

    for tag in ("opencv-matrix", "opencv-nd-matrix"):
        OpenCVYamlLoader.add_constructor(f"tag:yaml.org,2002:{tag}", _construct_matrix)
        OpenCVYamlLoader.add_constructor(f"!{tag}", _construct_matrix)
    return OpenCVYamlLoader


def _construct_matrix(loader: Any, node: Any) -> Any:
    fields = loader.construct_mapping(node, deep=True)
    return _matrix_from_fields(fields)


#: OpenCV FileStorage element types too narrow for calibration values (8- and 16-bit integers: a focal
#: length of 533.98 px stored as ``u`` becomes 21).
_NARROW_TYPES = {"u": "8-bit unsigned", "c": "8-bit signed", "w": "16-bit unsigned", "s": "16-bit signed"}


class MatrixTypeError(ValueError):
    """An ``!!opencv-matrix`` whose ``dt`` cannot hold calibration values."""


def _check_matrix_type(dt: Any) -> None:
    code = str(dt).strip() if dt is not None else "d"
    channels, kind = code[:-1], code[-1:]  # e.g. "3d": three channels of doubles
    if kind in _NARROW_TYPES and (not channels or channels.isdigit()):
        raise MatrixTypeError(f"a matrix of dt: {dt} ({_NARROW_TYPES[kind]} integers) cannot hold calibration "
                              "values; expected dt: d or f")
    if not kind or kind not in "dfih" or (channels and not channels.isdigit()):
        raise MatrixTypeError(f"unknown matrix element type dt: {dt!r} (OpenCV's are u c w s i f d h; "
                              "calibrations use d or f)")


def _matrix_from_fields(fields: dict) -> Any:
    _check_matrix_type(fields.get("dt"))
    try:
        data = np.asarray(fields["data"], dtype=np.float64)
        if "rows" in fields and "cols" in fields:
            return data.reshape(int(fields["rows"]), int(fields["cols"]))
        if "sizes" in fields:
            return data.reshape([int(s) for s in fields["sizes"]])
        return data
    except (KeyError, TypeError, ValueError):
        return fields


def parse_yaml(text: str, path: str) -> Any:
    """Parse YAML text (OpenCV's header line dropped, its matrix tags understood)."""
    import yaml

    lines = text.splitlines()
    if lines and lines[0].startswith("%YAML"):
        lines = lines[1:]
    try:
        return yaml.load("\n".join(lines), Loader=_opencv_yaml_loader())  # noqa: S506 (a SafeLoader subclass)
    except RecursionError:
        raise CalibrationError("YAML nested too deeply", path) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise CalibrationError(f"not valid YAML{where}: {getattr(exc, 'problem', exc)}", path) from exc


def _node_value(node) -> Any:
    """A cv2.FileNode as Python values (maps -> dict, seqs -> list, matrices -> np.ndarray)."""
    if node.isMap():
        keys = list(node.keys())
        if {"rows", "cols", "data"} <= set(keys) or {"sizes", "data"} <= set(keys):
            _check_matrix_type(node.getNode("dt").string() if "dt" in keys else "d")
            return np.asarray(node.mat(), dtype=np.float64)
        return {k: _node_value(node.getNode(k)) for k in keys}
    if node.isSeq():
        return [_node_value(node.at(i)) for i in range(node.size())]
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return float(node.real())
    if node.isString():
        return node.string()
    return None


def read_filestorage(text: str) -> dict[str, Any] | None:
    """All top-level entries of an OpenCV FileStorage text (YAML or XML), or None if OpenCV cannot read it.

    The text is parsed from memory (``FILE_STORAGE_MEMORY``): OpenCV never opens the file itself, so any
    file name works and the file was read once, safely, by the caller.
    """
    import cv2

    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except (cv2.error, SystemError, ValueError):
        return None
    try:
        if not fs.isOpened():
            return None
        root = fs.root()
        if not root.isMap():
            return None
        return {k: _node_value(root.getNode(k)) for k in root.keys()}
    except MatrixTypeError:
        raise
    except (cv2.error, SystemError, ValueError, RecursionError):
        return None
    finally:
        fs.release()


def load_structured(path: Path, text: str) -> dict[str, Any] | None:
    """The file's top-level mapping: via ``cv2.FileStorage`` for OpenCV files, else PyYAML.

    Returns None when the text is neither YAML mapping nor OpenCV XML. Malformed YAML that
    otherwise looks like YAML raises :class:`CalibrationError`.
    """
    try:
        if looks_like_filestorage(text) or looks_like_xml(text):
            data = read_filestorage(text)
            if data is not None:
                return data
            if looks_like_xml(text):
                raise CalibrationError("OpenCV could not parse this XML file", str(path))
        data = parse_yaml(text, str(path))
    except MatrixTypeError as exc:
        raise CalibrationError(str(exc), str(path)) from None
    return data if isinstance(data, dict) else None
