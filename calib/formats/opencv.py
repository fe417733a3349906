"""OpenCV FileStorage calibrations (YAML or XML), as OpenCV's ``stereo_calib`` sample writes them.

Accepted layouts:
- the sample's pair ``intrinsics.yml`` (M1 D1 M2 D2) + ``extrinsics.yml`` (R T R1 R2 P1 P2 Q): the
  path may name either file (the other is found by swapping ``intrinsics``/``extrinsics`` in its
  name) or the folder holding them;
- one file with all keys.

Keys: ``M1``/``K1``/``cameraMatrix1`` (and 2), ``D1``/``distCoeffs1`` (4, 5, 8, 12 or 14 coefficients),
``R`` (3x3, or a 3-element Rodrigues vector), ``T``, optional ``R1 R2 P1 P2 Q``; image size from
``image_width``/``image_height``, ``width``/``height`` or ``image_size``/``imageSize`` ([w, h]) when
present.

Units: OpenCV files do not say the unit of ``T``. A ``units`` string entry (stereopipe's writer adds
one) is used when present; otherwise :class:`ReadOptions` ``units`` (and ``square_size`` for a board
calibration in squares) give it; with neither, ``T`` is kept as is and ``source_units="squares"``
(OpenCV's sample calibrates with square size 1).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from calib.errors import CalibrationError
from calib.formats._common import ReadOptions, as_array, build, check_rotation, size_or_error
from calib.model import StereoCalibration
from calib.units import SQUARES, metres_per_unit, normalize_units

_DIST_SIZES = (4, 5, 8, 12, 14)
_ALIASES = {
    "K1": ("M1", "K1", "cameraMatrix1", "camera_matrix_1", "cameraMatrixL"),
    "K2": ("M2", "K2", "cameraMatrix2", "camera_matrix_2", "cameraMatrixR"),
    "D1": ("D1", "distCoeffs1", "dist_coeffs_1", "distCoeffsL"),
    "D2": ("D2", "distCoeffs2", "dist_coeffs_2", "distCoeffsR"),
    "R": ("R",),
    "T": ("T",),
}
_INTRINSIC_KEYS = {a for k in ("K1", "K2", "D1", "D2") for a in _ALIASES[k]}
_EXTRINSIC_KEYS = {"R", "T"}


def sniff(data: dict[str, Any]) -> bool:
    """True for a mapping with OpenCV-style stereo keys (camera matrices or R and T)."""
    keys = set(data)
    return bool(keys & _INTRINSIC_KEYS) or _EXTRINSIC_KEYS <= keys


def partner_path(path: Path) -> Path | None:
    """The other file of an ``intrinsics``/``extrinsics`` pair, if it exists next to ``path``."""
    name = path.name
    for a, b in (
        ("intrinsics", "extrinsics"),
        ("extrinsics", "intrinsics"),
        ("Intrinsics", "Extrinsics"),
        ("Extrinsics", "Intrinsics"),
    ):
        if a in name:
            base = name.replace(a, b)
            stem = Path(base).stem
            for cand in [base] + [stem + ext for ext in (".yml", ".yaml", ".xml")]:
                p = path.with_name(cand)
                if p.is_file():
                    return p
    return None


def pair_in_folder(folder: Path) -> Path | None:
    """``intrinsics.{yml,yaml,xml}`` (or ``extrinsics.*``) in ``folder``, if present."""
    for stem in ("intrinsics", "extrinsics"):
        for ext in (".yml", ".yaml", ".xml"):
            p = folder / f"{stem}{ext}"
            if p.is_file():
                return p
    return None


def _get(data: dict[str, Any], name: str) -> tuple[str, Any] | tuple[None, None]:
    for alias in _ALIASES[name]:
        if alias in data:
            return alias, data[alias]
    return None, None


def _file_size(data: dict[str, Any], path: str) -> tuple[int, int] | None:
    for wk, hk in (("image_width", "image_height"), ("width", "height"), ("imageWidth", "imageHeight")):
        if wk in data and hk in data:
            return (as_array(data[wk], path, wk, (1,))[0], as_array(data[hk], path, hk, (1,))[0])
    for key in ("image_size", "imageSize", "img_size"):
        if key in data:
            v = as_array(data[key], path, key, (2,))
            return (v[0], v[1])
    return None


def _units_factor(data: dict[str, Any], options: ReadOptions, path: str) -> tuple[float, str]:
    """(metres per unit of T in the file, recorded source units)."""
    file_units = data.get("units")
    if isinstance(file_units, str) and file_units.strip():
        u = normalize_units(file_units, path, "units")
        if u != SQUARES or options.square_size is None:
            return (1.0, SQUARES) if u == SQUARES else (metres_per_unit(u), u)
    if options.square_size is not None:
        if not (np.isfinite(options.square_size) and options.square_size > 0):
            raise CalibrationError(f"square size must be > 0, got {options.square_size}", path, "square_size")
        if not options.units or normalize_units(options.units) == SQUARES:
            raise CalibrationError(
                "a square size needs its length unit (units='m', 'mm', ...)", path, "units"
            )
        u = normalize_units(options.units, path, "units")
        return options.square_size * metres_per_unit(u), u
    if options.units:
        u = normalize_units(options.units, path, "units")
        return (1.0, SQUARES) if u == SQUARES else (metres_per_unit(u), u)
    return 1.0, SQUARES


def read(path: Path, data: dict[str, Any], options: ReadOptions, load: Any) -> StereoCalibration:
    """Build the rig from one FileStorage mapping (plus its intrinsics/extrinsics partner if needed).

    ``load(path) -> dict`` loads another FileStorage file (the partner).
    """
    merged = dict(data)
    sources = [str(path)]
    has_intr = any(_get(merged, k)[0] for k in ("K1", "K2"))
    has_extr = _EXTRINSIC_KEYS <= set(merged)
    if not (has_intr and has_extr):
        other = partner_path(path)
        if other is not None:
            other_data = load(other)
            for k, v in other_data.items():
                merged.setdefault(k, v)
            sources.append(str(other))
    where = " + ".join(sources)
    for name in ("K1", "D1", "K2", "D2", "R", "T"):
        if _get(merged, name)[0] is None:
            alts = "/".join(_ALIASES[name])
            hint = ""
            if name in ("K1", "K2", "D1", "D2") and len(sources) == 1:
                hint = " (no intrinsics file found next to it)"
            elif len(sources) == 1:
                hint = " (no extrinsics file found next to it)"
            raise CalibrationError(f"missing ({alts} expected){hint}", where, name)
    fields: dict[str, Any] = {}
    for name in ("K1", "K2"):
        key, v = _get(merged, name)
        fields[name] = as_array(v, where, key, (3, 3))
    for name in ("D1", "D2"):
        key, v = _get(merged, name)
        fields[name] = as_array(v, where, key, sizes=_DIST_SIZES)
    R = as_array(merged["R"], where, "R")
    if R.size == 3:  # a Rodrigues rotation vector, as some tools write R
        import cv2

        R = cv2.Rodrigues(R.reshape(3, 1))[0]
    fields["R"] = check_rotation(as_array(R, where, "R", (3, 3)), where, "R")
    T = as_array(merged["T"], where, "T", (3,))
    for name, shape in (("R1", (3, 3)), ("R2", (3, 3)), ("P1", (3, 4)), ("P2", (3, 4)), ("Q", (4, 4))):
        if name in merged:
            fields[name] = as_array(merged[name], where, name, shape)
    factor, units = _units_factor(merged, options, where)
    if factor != 1.0:
        T = T * factor
        for name in ("P1", "P2"):
            if name in fields:
                fields[name] = fields[name].copy()
                fields[name][:, 3] *= factor
        if "Q" in fields:
            fields["Q"] = fields["Q"].copy()
            fields["Q"][3, :] /= factor
    recorded = merged.get("source_units")
    if isinstance(recorded, str) and recorded.strip() and units != SQUARES:
        units = normalize_units(recorded, where, "source_units")
    size = size_or_error(_file_size(merged, where), options, where)
    extra = {}
    if isinstance(merged.get("ndisp"), int | float):
        fields["ndisp"] = int(merged["ndisp"])
    for key in ("rms", "rms_stereo", "calibration_time", "square_size"):
        if key in merged:
            extra[key] = merged[key]
    return build(where, T=T, image_size=size, source_units=units, extra=extra, **fields)


def _dist_row(D: np.ndarray) -> np.ndarray:
    return np.asarray(D, dtype=np.float64).reshape(1, -1)


def write(calib: StereoCalibration, path: Path) -> None:
    """Write one OpenCV FileStorage YAML/XML file (format from the suffix) with every field.

    Keys: M1 D1 M2 D2 R T [R1 R2 P1 P2 Q], image_width, image_height, units (the unit of T: "m", or
    "squares" for a calibration without metric scale), source_units and ndisp when known. Doubles
    are written by OpenCV with 17 significant digits, so reading back is exact.
    """
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise CalibrationError("OpenCV cannot open the file for writing", str(path))
    try:
        fs.write("image_width", int(calib.image_size[0]))
        fs.write("image_height", int(calib.image_size[1]))
        fs.write("units", SQUARES if calib.source_units == SQUARES else "m")
        fs.write("source_units", str(calib.source_units))
        fs.write("M1", np.asarray(calib.K1, np.float64))
        fs.write("D1", _dist_row(calib.D1))
        fs.write("M2", np.asarray(calib.K2, np.float64))
        fs.write("D2", _dist_row(calib.D2))
        fs.write("R", np.asarray(calib.R, np.float64))
        fs.write("T", np.asarray(calib.T, np.float64).reshape(3, 1))
        for name in ("R1", "R2", "P1", "P2", "Q"):
            value = getattr(calib, name)
            if value is not None:
                fs.write(name, np.asarray(value, np.float64))
        if calib.ndisp is not None:
            fs.write("ndisp", int(calib.ndisp))
    finally:
        fs.release()
