"""stereopipe's own calibration file: one YAML document, metres, OpenCV's matrix names.

Schema (version 1)::

    format: stereopipe-calibration     # required: identifies the file
    version: 1                         # required: schema version
    image_size: [640, 480]             # width, height in pixels of the calibrated images (if absent,
                                       # load_calibration's image_size argument is required)
    translation_units: m               # unit of T, P2[:, 3] and Q: "m" (default; the writer always
                                       # uses metres), "mm", "cm", ... (converted to metres on
                                       # reading), or "squares" for a board calibration without
                                       # metric scale
    source_units: mm                   # the unit the original source used (information only)
    left:                              # required: the reference camera
      K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]   # 3x3 camera matrix, pixels
      D: [k1, k2, p1, p2, k3]          # OpenCV distortion order; 0, 4, 5, 8, 12 or 14 values
    right:                             # required: same keys as left
      K: [[...], [...], [...]]
      D: [...]
    R: [[...], [...], [...]]           # required: 3x3 rotation, X_right = R X_left + T
    T: [tx, ty, tz]                    # required: translation, metres (tx < 0 for a right camera
                                       # to the right of the left one)
    rectification:                     # optional: as cv2.stereoRectify returns them
      R1: [[...]]                      # 3x3
      R2: [[...]]                      # 3x3
      P1: [[...]]                      # 3x4, pixels
      P2: [[...]]                      # 3x4, P2[0, 3] = -f * B (B in metres)
      Q: [[...]]                       # 4x4 disparity-to-depth, cv2.reprojectImageTo3D convention
    ndisp: 70                          # optional: disparity search bound from the source, pixels
    source: "../data/calib.txt"        # optional, information only: what the calibration was made
                                       # from (on reading, ``source`` becomes the file's own path)
    extra: {}                          # optional: free-form information (e.g. Middlebury's vmin, vmax)

Numbers are plain YAML floats written with Python's shortest round-trip ``repr``, so writing and
reading back gives bit-identical matrices. Unknown top-level keys are an error (a typo would
otherwise be silently ignored).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from calib.errors import CalibrationError
from calib.formats._common import ReadOptions, as_array, build, check_rotation, size_or_error
from calib.model import StereoCalibration
from calib.units import SQUARES, metres_per_unit, normalize_units

FORMAT_NAME = "stereopipe-calibration"
VERSION = 1
_DIST_SIZES = (0, 4, 5, 8, 12, 14)
_TOP_KEYS = {
    "format",
    "version",
    "image_size",
    "translation_units",
    "source_units",
    "left",
    "right",
    "R",
    "T",
    "rectification",
    "ndisp",
    "source",
    "extra",
}
_RECT_SHAPES = {"R1": (3, 3), "R2": (3, 3), "P1": (3, 4), "P2": (3, 4), "Q": (4, 4)}


def sniff(data: dict[str, Any]) -> bool:
    """True for a mapping with ``format: stereopipe-calibration``."""
    return data.get("format") == FORMAT_NAME


def read(path: Path, data: dict[str, Any], options: ReadOptions) -> StereoCalibration:
    """Build the rig from the parsed YAML mapping (see the module docstring for the schema)."""
    where = str(path)
    version = data.get("version")
    if version != VERSION:
        raise CalibrationError(
            f"unsupported schema version {version!r} (this reader knows {VERSION})", where, "version"
        )
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise CalibrationError(f"unknown key(s) {', '.join(map(str, unknown))}", where)
    cams = {}
    for side in ("left", "right"):
        cam = data.get(side)
        if not isinstance(cam, dict):
            raise CalibrationError("missing or not a mapping with K and D", where, side)
        cams[side] = (
            as_array(cam.get("K"), where, f"{side}.K", (3, 3)),
            as_array(cam.get("D", []), where, f"{side}.D", sizes=_DIST_SIZES),
        )
    R = check_rotation(as_array(data.get("R"), where, "R", (3, 3)), where, "R")
    T = as_array(data.get("T"), where, "T", (3,))
    size = None
    if "image_size" in data:
        raw = data["image_size"]
        if isinstance(raw, list | tuple) and any(isinstance(v, bool) for v in raw):
            raise CalibrationError(f"expected two whole numbers of pixels, got {raw}", where, "image_size")
        size = tuple(as_array(raw, where, "image_size", (2,)))
    size = size_or_error(size, options, where)
    t_units = normalize_units(data.get("translation_units", "m"), where, "translation_units")
    source_units = SQUARES if t_units == SQUARES else str(data.get("source_units", t_units))
    rect = data.get("rectification") or {}
    if not isinstance(rect, dict):
        raise CalibrationError("expected a mapping with R1 R2 P1 P2 Q", where, "rectification")
    fields = {
        name: as_array(rect[name], where, f"rectification.{name}", shape)
        for name, shape in _RECT_SHAPES.items()
        if name in rect
    }
    if t_units not in ("m", SQUARES):  # a hand-written file in mm, cm, ...: convert to metres
        factor = metres_per_unit(t_units)
        T = T * factor
        for name in ("P1", "P2"):
            if name in fields:
                fields[name][:, 3] *= factor
        if "Q" in fields:
            fields["Q"][3, :] /= factor
    ndisp = data.get("ndisp")
    if ndisp is not None and not isinstance(ndisp, int):
        raise CalibrationError(f"expected an integer, got {ndisp!r}", where, "ndisp")
    extra = data.get("extra") or {}
    if not isinstance(extra, dict):
        raise CalibrationError("expected a mapping", where, "extra")
    return build(
        where,
        K1=cams["left"][0],
        D1=cams["left"][1],
        K2=cams["right"][0],
        D2=cams["right"][1],
        R=R,
        T=T,
        image_size=size,
        source_units=source_units,
        ndisp=ndisp,
        extra=dict(extra),
        **fields,
    )


def _plain(value: Any) -> Any:
    """numpy values -> plain Python (lists of floats, ints), recursively, for YAML."""
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value] if value.ndim > 1 else [float(v) for v in value.astype(np.float64)]
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return str(value)


def to_mapping(calib: StereoCalibration) -> dict[str, Any]:
    """The schema mapping of ``calib`` (plain Python values)."""
    out: dict[str, Any] = {
        "format": FORMAT_NAME,
        "version": VERSION,
        "image_size": [int(calib.image_size[0]), int(calib.image_size[1])],
        "translation_units": SQUARES if calib.source_units == SQUARES else "m",
        "source_units": str(calib.source_units),
        "left": {"K": _plain(calib.K1), "D": _plain(calib.D1)},
        "right": {"K": _plain(calib.K2), "D": _plain(calib.D2)},
        "R": _plain(calib.R),
        "T": _plain(calib.T),
    }
    rect = {name: _plain(getattr(calib, name)) for name in _RECT_SHAPES if getattr(calib, name) is not None}
    if rect:
        out["rectification"] = rect
    if calib.ndisp is not None:
        out["ndisp"] = int(calib.ndisp)
    if calib.source:
        out["source"] = str(calib.source)
    if calib.extra:
        out["extra"] = _plain(calib.extra)
    return out


@functools.cache
def _dumper() -> type:
    """A PyYAML SafeDumper writing matrix rows in flow style ([a, b, c]), mappings in block style."""
    import yaml

    class Dumper(yaml.SafeDumper):
        pass

    def represent_list(dumper: yaml.SafeDumper, value: list) -> yaml.Node:
        flow = all(not isinstance(v, list | dict) for v in value)
        return dumper.represent_sequence("tag:yaml.org,2002:seq", value, flow_style=flow)

    Dumper.add_representer(list, represent_list)
    return Dumper


def write(calib: StereoCalibration, path: Path) -> None:
    """Write ``calib`` in the schema above."""
    import yaml

    text = "# stereopipe stereo calibration (schema: calib/formats/stereopipe_yaml.py)\n" + yaml.dump(
        to_mapping(calib), Dumper=_dumper(), sort_keys=False, allow_unicode=True, width=110
    )
    Path(path).write_text(text, encoding="utf-8")
