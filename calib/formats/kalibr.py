"""Kalibr camera-chain YAML (``camchain.yaml``): pinhole cameras with radial-tangential distortion.

::

    cam0:
      camera_model: pinhole
      intrinsics: [fu, fv, pu, pv]          # pixels
      distortion_model: radtan
      distortion_coeffs: [k1, k2, r1, r2]   # = OpenCV k1 k2 p1 p2
      resolution: [width, height]
    cam1:
      T_cn_cnm1:                            # 4x4: maps cam0 coordinates into cam1 (metres)
      - [r11, r12, r13, tx]
      - ...
      camera_model: pinhole
      ...

``cam1.T_cn_cnm1`` is OpenCV's ``[R | T]`` directly (X_1 = R X_0 + T). Only ``pinhole`` with ``radtan``
(or ``none``) is supported; ``equidistant``, ``fov``, ``omni``, ``eucm``, ``ds`` raise a
:class:`CalibrationError` saying so. Cameras beyond cam1 are ignored (noted in ``extra``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from calib.errors import CalibrationError
from calib.formats._common import ReadOptions, as_array, build, check_rotation, size_or_error
from calib.model import StereoCalibration


def sniff(data: dict[str, Any]) -> bool:
    """True for a mapping with ``cam0``/``cam1`` entries holding ``intrinsics``."""
    cam0, cam1 = data.get("cam0"), data.get("cam1")
    return isinstance(cam0, dict) and "intrinsics" in cam0 and (cam1 is None or isinstance(cam1, dict))


def _camera(cam: dict[str, Any], name: str, path: str) -> tuple[np.ndarray, np.ndarray, tuple | None]:
    model = str(cam.get("camera_model", "pinhole")).strip().lower()
    dist = str(cam.get("distortion_model", "radtan")).strip().lower()
    if model != "pinhole":
        raise CalibrationError(
            f"camera model {model!r} is not supported; only 'pinhole' (with radtan distortion) is",
            path,
            f"{name}.camera_model",
        )
    if dist not in ("radtan", "none"):
        raise CalibrationError(
            f"distortion model {dist!r} is not supported; only 'radtan' (OpenCV k1 k2 p1 p2) is"
            + (" (equidistant is the fisheye model, not implemented)" if dist == "equidistant" else ""),
            path,
            f"{name}.distortion_model",
        )
    fu, fv, pu, pv = as_array(cam.get("intrinsics"), path, f"{name}.intrinsics", (4,))
    K = np.array([[fu, 0.0, pu], [0.0, fv, pv], [0.0, 0.0, 1.0]])
    coeffs = cam.get("distortion_coeffs", [])
    D = as_array(
        coeffs if coeffs is not None else [],
        path,
        f"{name}.distortion_coeffs",
        sizes=(0, 4) if dist == "radtan" else (0,),
    )
    size = None
    if cam.get("resolution") is not None:
        size = tuple(float(v) for v in as_array(cam["resolution"], path, f"{name}.resolution", (2,)))
    return K, D, size


def read(path: Path, data: dict[str, Any], options: ReadOptions) -> StereoCalibration:
    """Build the rig from cam0 (left) and cam1 (right) of a camchain mapping."""
    where = str(path)
    if not isinstance(data.get("cam1"), dict):
        raise CalibrationError("a stereo rig needs cam0 and cam1; cam1 is missing", where, "cam1")
    K1, D1, s1 = _camera(data["cam0"], "cam0", where)
    K2, D2, s2 = _camera(data["cam1"], "cam1", where)
    if s1 and s2 and s1 != s2:
        raise CalibrationError(f"resolution {' x '.join(f'{v:g}' for v in s2)} differs from cam0's "
                               f"{' x '.join(f'{v:g}' for v in s1)}", where, "cam1.resolution")
    Tm = as_array(data["cam1"].get("T_cn_cnm1"), where, "cam1.T_cn_cnm1", (4, 4))
    if not np.allclose(Tm[3], [0, 0, 0, 1]):
        raise CalibrationError("last row must be [0, 0, 0, 1]", where, "cam1.T_cn_cnm1")
    R = check_rotation(Tm[:3, :3], where, "cam1.T_cn_cnm1")
    extra: dict[str, Any] = {}
    others = sorted(k for k in data if k.startswith("cam") and k not in ("cam0", "cam1"))
    if others:
        extra["ignored_cameras"] = others
    for key in ("rostopic",):
        topics = [data[c].get(key) for c in ("cam0", "cam1")]
        if any(topics):
            extra["rostopics"] = topics
    size = size_or_error(s1, options, where)
    return build(
        where,
        K1=K1,
        D1=D1,
        K2=K2,
        D2=D2,
        R=R,
        T=Tm[:3, 3].copy(),
        image_size=size,
        source_units="m",
        extra=extra,
    )
