"""KITTI calibration text files: ``calib_cam_to_cam.txt`` (raw data) and per-frame ``calib/*.txt``.

Both are ``key: numbers`` lines. ``calib_cam_to_cam.txt`` has, per camera ``xx`` = 00..03, ``S_xx``,
``K_xx``, ``D_xx``, ``R_xx``, ``T_xx`` (unrectified) and ``S_rect_xx``, ``R_rect_xx``, ``P_rect_xx``
(rectified, 3x4, pixels and metres). The per-frame form (stereo/flow and object benchmarks) has
``P0``..``P3`` (and sometimes ``R0_rect``, ``Tr_velo_to_cam``, ...), with no image size.

KITTI's published images are rectified, so this reader returns a rectified rig built from the two
rectified projection matrices ``P_i = K [I | t_i]`` (``t_i`` the camera's offset in the rectified
cam-0 frame, metres): ``K1 = P_l[:, :3]``, ``K2 = P_r[:, :3]``, baseline ``B = t_l,x - t_r,x``, R = I,
T = (-B, 0, 0). Cameras 02/03 (colour) are the default, 00/01 (grey) on request; the small y/z
offsets of ``t_i`` are kept in ``extra``. For unrectified raw images, ``kitti_raw`` reads the
unrectified cameras ``K_xx D_xx R_xx T_xx`` of ``calib_cam_to_cam.txt`` instead.
"""

from __future__ import annotations

import re

import numpy as np

from calib.errors import CalibrationError
from calib.formats._common import ReadOptions, as_array, build, check_rotation, rectified_rig, size_or_error
from calib.model import StereoCalibration

_LINE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*:\s*(.*?)\s*$")


def sniff(text: str) -> bool:
    """True for either KITTI form (``P_rect_0x:`` lines, or ``P0:``..``P3:`` lines of 12 numbers)."""
    if re.search(r"^\s*P_rect_0[0-3]\s*:", text, re.M):
        return True
    return len(re.findall(r"^\s*P[0-3]\s*:(\s+[-+0-9.eE]+){12}\s*$", text, re.M)) >= 2


def parse_fields(text: str, path: str) -> dict[str, str]:
    fields: dict[str, str] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        m = _LINE.match(line)
        if not m:
            raise CalibrationError(f"line {n}: expected 'key: values', got {line.strip()!r:.60}", path)
        fields[m.group(1)] = m.group(2)
    return fields


def _numbers(fields: dict[str, str], key: str, path: str, shape: tuple[int, ...]) -> np.ndarray:
    raw = fields.get(key)
    if raw is None:
        raise CalibrationError("missing", path, key)
    try:
        values = [float(v) for v in raw.split()]
    except ValueError as exc:
        raise CalibrationError(f"expected numbers, got {raw!r:.60}", path, key) from exc
    return as_array(values, path, key, shape)


def camera_pair(cameras: str | None, path: str) -> tuple[int, int]:
    """Camera indices from "02/03" (default), "00/01", "2/3", "0,1", ..."""
    if not cameras:
        return 2, 3
    parts = re.split(r"[/,\s]+", cameras.strip())
    try:
        pair = tuple(int(p) for p in parts if p)
    except ValueError:
        pair = ()
    if len(pair) != 2 or not all(0 <= c <= 3 for c in pair) or pair[0] == pair[1]:
        raise CalibrationError(
            f"expected a KITTI camera pair such as '02/03' or '00/01', got {cameras!r}", path, "cameras"
        )
    return pair  # type: ignore[return-value]


def read_raw(
    path: str, fields: dict[str, str], left: int, right: int, options: ReadOptions
) -> StereoCalibration:
    """The unrectified rig of ``calib_cam_to_cam.txt``: ``K_xx D_xx R_xx T_xx`` (X_xx = R_xx X_00 + T_xx).

    Left to right: ``R = R_r R_l^T``, ``T = T_r - R T_l`` (metres); image size ``S_xx``.
    """
    cams = []
    for c in (left, right):
        k = f"{c:02d}"
        cams.append(
            (
                _numbers(fields, f"K_{k}", path, (3, 3)),
                _numbers(fields, f"D_{k}", path, (5,)),
                check_rotation(_numbers(fields, f"R_{k}", path, (3, 3)), path, f"R_{k}"),
                _numbers(fields, f"T_{k}", path, (3,)),
            )
        )
    (Kl, Dl, Rl, Tl), (Kr, Dr, Rr, Tr) = cams
    size_key = f"S_{left:02d}"
    file_size = tuple(_numbers(fields, size_key, path, (2,))) if size_key in fields else None
    R = Rr @ Rl.T
    extra = {
        "kitti_form": "calib_cam_to_cam (raw, unrectified)",
        "kitti_cameras": [f"{left:02d}", f"{right:02d}"],
    }
    return build(
        path,
        K1=Kl,
        D1=Dl,
        K2=Kr,
        D2=Dr,
        R=R,
        T=Tr - R @ Tl,
        image_size=size_or_error(file_size, options, path),
        source_units="m",
        extra=extra,
    )


def read(path: str, text: str, options: ReadOptions) -> StereoCalibration:
    """Parse either KITTI form into a rectified rig (metres), or the raw rig with ``options.kitti_raw``."""
    fields = parse_fields(text, path)
    left, right = camera_pair(options.cameras, path)
    if options.kitti_raw:
        if not any(k.startswith("K_") for k in fields):
            raise CalibrationError(
                "the raw (unrectified) cameras need calib_cam_to_cam.txt's K_xx D_xx R_xx T_xx",
                path,
                f"K_{left:02d}",
            )
        return read_raw(path, fields, left, right, options)
    if any(k.startswith("P_rect_") for k in fields):
        keys = (f"P_rect_{left:02d}", f"P_rect_{right:02d}")
        size_key = f"S_rect_{left:02d}"
        file_size = tuple(_numbers(fields, size_key, path, (2,))) if size_key in fields else None
        form = "calib_cam_to_cam"
    else:
        keys = (f"P{left}", f"P{right}")
        file_size = None
        form = "per-frame calib"
    Pl = _numbers(fields, keys[0], path, (3, 4))
    Pr = _numbers(fields, keys[1], path, (3, 4))
    Kl, Kr = Pl[:, :3].copy(), Pr[:, :3].copy()
    for key, K in zip(keys, (Kl, Kr), strict=True):
        if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1) > 1e-9:
            raise CalibrationError(
                "left 3x3 block is not a camera matrix (fx, fy > 0, K[2,2] = 1)", path, key
            )
    tl = np.linalg.solve(Kl, Pl[:, 3])
    tr = np.linalg.solve(Kr, Pr[:, 3])
    baseline = float(tl[0] - tr[0])
    if not baseline > 0:
        raise CalibrationError(
            f"baseline t_x({keys[0]}) - t_x({keys[1]}) = {baseline:.6g} m must be > 0 (is the pair swapped?)",
            path,
            keys[1],
        )
    size = size_or_error(file_size, options, path)
    extra = {
        "kitti_form": form,
        "kitti_cameras": [f"{left:02d}", f"{right:02d}"],
        "offset_left_m": [float(v) for v in tl],
        "offset_right_m": [float(v) for v in tr],
    }
    return rectified_rig(Kl, Kr, baseline, size, path, keys[1], source_units="m", extra=extra)
