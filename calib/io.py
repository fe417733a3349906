"""Read any supported stereo calibration file (format chosen by content) and write stereopipe/OpenCV files.

Supported inputs (see each reader's module docstring in :mod:`calib.formats`):

=====================  =====================================================================
format name            what it is
=====================  =====================================================================
``stereopipe``         stereopipe's own YAML schema (:mod:`calib.formats.stereopipe_yaml`)
``opencv``             OpenCV FileStorage YAML/XML, ``stereo_calib``'s intrinsics.yml +
                       extrinsics.yml pair or one file (:mod:`calib.formats.opencv`)
``ros``                ROS camera_info pair left.yaml + right.yaml (:mod:`calib.formats.ros`)
``kitti``              KITTI calib_cam_to_cam.txt or per-frame P0..P3 calib (:mod:`calib.formats.kitti`)
``middlebury``         Middlebury / ETH3D calib.txt (:mod:`calib.formats.middlebury`)
``kalibr``             Kalibr camchain YAML, pinhole-radtan (:mod:`calib.formats.kalibr`)
=====================  =====================================================================

Example:
    >>> from calib.io import load_calibration
    >>> calib = load_calibration("Motorcycle/calib.txt")  # Middlebury 2014: baseline=193.001 (mm)
    >>> calib.baseline            # metres
    0.193001
"""

from __future__ import annotations

import os
from pathlib import Path

from calib.atomic import atomic_path
from calib.errors import CalibrationError
from calib.formats import kalibr, kitti, middlebury, opencv, ros, stereopipe_yaml
from calib.formats._common import ReadOptions, read_text
from calib.formats.structured import load_structured
from calib.model import StereoCalibration

FORMATS = ("stereopipe", "opencv", "ros", "kitti", "middlebury", "kalibr")
_FOLDER_FILES = (
    "calibration.yaml",
    "calib.yaml",
    "stereo.yaml",
    "calib.txt",
    "calib_cam_to_cam.txt",
    "camchain.yaml",
    "stereo_calibration.yml",
)


def _resolve_folder(folder: Path) -> Path:
    """The calibration file to read from a folder (an OpenCV pair, a ROS pair, or one known name)."""
    pair = opencv.pair_in_folder(folder)
    if pair is not None:
        return pair
    for ext in (".yaml", ".yml"):
        if (folder / f"left{ext}").is_file() and (folder / f"right{ext}").is_file():
            return folder / f"left{ext}"
    for name in _FOLDER_FILES:
        if (folder / name).is_file():
            return folder / name
    chains = sorted(folder.glob("*camchain*.yaml"))
    if len(chains) == 1:
        return chains[0]
    candidates = sorted(p for ext in ("*.yaml", "*.yml", "*.xml", "*.txt") for p in folder.glob(ext))
    if len(candidates) == 1:
        return candidates[0]
    found = ", ".join(p.name for p in candidates[:8]) or "no .yaml/.yml/.xml/.txt files"
    raise CalibrationError(
        f"cannot tell which calibration file to use in this folder ({found}); name the file", str(folder)
    )


def _load_mapping(path: Path) -> dict:
    data = load_structured(path, read_text(path))
    if data is None:
        raise CalibrationError("not a YAML/XML mapping", str(path))
    return data


def detect_format(path: str | os.PathLike) -> str:
    """The format name (one of :data:`FORMATS`) of a calibration file or folder, from its content."""
    return _read(Path(path), ReadOptions(), detect_only=True)  # type: ignore[return-value]


def _read(path: Path, options: ReadOptions, detect_only: bool = False) -> StereoCalibration | str:
    if not path.exists():
        raise CalibrationError("no such file or folder", str(path))
    folder = path if path.is_dir() else None
    if folder is not None:
        path = _resolve_folder(folder)
    text = read_text(path)
    if not text.strip():
        raise CalibrationError("the file is empty", str(path))
    if middlebury.sniff(text):
        return "middlebury" if detect_only else middlebury.read(str(path), text, options)
    if kitti.sniff(text):
        return "kitti" if detect_only else kitti.read(str(path), text, options)
    data = load_structured(path, text)
    if data is not None:
        if stereopipe_yaml.sniff(data):
            return "stereopipe" if detect_only else stereopipe_yaml.read(path, data, options)
        if kalibr.sniff(data):
            return "kalibr" if detect_only else kalibr.read(path, data, options)
        if ros.sniff(data):
            if detect_only:
                return "ros"
            left, right = ros.pair_paths(folder if folder is not None else path)
            return ros.read(left, _load_mapping(left), right, _load_mapping(right), options)
        if opencv.sniff(data):
            return "opencv" if detect_only else opencv.read(path, data, options, _load_mapping)
    raise CalibrationError(
        "unknown calibration format (expected stereopipe YAML, OpenCV YAML/XML, ROS camera_info, "
        "KITTI calib, Middlebury/ETH3D calib.txt or Kalibr camchain)",
        str(path),
    )


def load_calibration(
    path: str | os.PathLike,
    image_size: tuple[int, int] | None = None,
    *,
    units: str | None = None,
    square_size: float | None = None,
    cameras: str | None = None,
    kitti_raw: bool = False,
) -> StereoCalibration:
    """Read a stereo calibration, choosing the reader from the file's content.

    Args:
        path: a calibration file, or a folder holding one (an OpenCV intrinsics/extrinsics pair, a
            ROS left.yaml/right.yaml pair, calib.txt, calib_cam_to_cam.txt, a camchain, ...).
        image_size: (width, height) of the images, used when the file does not give it (OpenCV
            stereo_calib output, KITTI per-frame calib). A size in the file takes precedence.
        units: length unit of the file's translations where the format does not say (OpenCV files):
            "m", "mm", "cm", ... or "squares".
        square_size: for an OpenCV board calibration made in units of squares: the square side in
            ``units``; T is multiplied by it (and converted to metres).
        cameras: KITTI camera pair, "02/03" (colour, default) or "00/01".
        kitti_raw: KITTI calib_cam_to_cam.txt: return the unrectified, distorted rig (K_xx D_xx R_xx
            T_xx) for raw images, instead of the rectified one.

    Returns:
        The :class:`StereoCalibration`, translations in metres (``source_units`` says what the file
        had; "squares" when no metric scale is known).

    Raises:
        CalibrationError: unknown format, missing or malformed fields, NaN, non-rotation R,
            zero or negative baseline, no image size — naming the file and the field.
        TypeError: ``path`` is not a path.
    """
    from calib.image_file import require_path

    require_path(path, "a calibration")
    opts = ReadOptions(
        image_size=tuple(image_size) if image_size is not None else None,  # type: ignore[arg-type]
        units=units,
        square_size=square_size,
        cameras=cameras,
        kitti_raw=kitti_raw,
    )
    result = _read(Path(path), opts)
    assert isinstance(result, StereoCalibration)
    return result


def save_calibration(calib: StereoCalibration, path: str | os.PathLike, fmt: str = "stereopipe") -> Path:
    """Write ``calib`` to ``path`` atomically (temporary file in the same folder, then rename).

    Args:
        fmt: ``"stereopipe"`` (own YAML schema) or ``"opencv"`` (FileStorage; YAML for .yml/.yaml,
            XML for .xml). Both read back losslessly with :func:`load_calibration`.

    Returns:
        The written path.
    """
    target = Path(path)
    if fmt not in ("stereopipe", "opencv"):
        raise CalibrationError(
            f"unknown output format {fmt!r}; expected 'stereopipe' or 'opencv'", str(target), "fmt"
        )
    suffix = target.suffix.lower()
    if fmt == "opencv" and suffix not in (".yml", ".yaml", ".xml"):
        raise CalibrationError("an OpenCV file needs a .yml, .yaml or .xml name", str(target))
    with atomic_path(target) as tmp_path:
        if fmt == "stereopipe":
            stereopipe_yaml.write(calib, tmp_path)
        else:
            opencv.write(calib, tmp_path)
    return target
