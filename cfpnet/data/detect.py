"""Recognise a stereo dataset's layout from its files and open it, without being told the family.

A path may be a single scene folder (Middlebury, ETH3D), a dataset root (a folder of scene folders,
a KITTI or SceneFlow tree), a folder of such roots, or a list file.
"""

from __future__ import annotations

import os
from pathlib import Path

from cfpnet.data.datasets import (
    ETH3DStereo,
    Kitti2012,
    Kitti2015,
    ListFileDataset,
    Middlebury2001,
    Middlebury2003,
    Middlebury2006,
    Middlebury2014,
    SceneFlow,
    StereoDataset,
)
from cfpnet.data.datasets.middlebury2001 import SCALES_2003
from cfpnet.data.datasets.middlebury2001 import match_layout as match_middlebury_v2
from cfpnet.data.datasets.middlebury2014 import is_middlebury2014_calib
from cfpnet.errors import DatasetError

#: What each recognised layout looks like (for error messages).
LAYOUTS = {
    "sceneflow": "frames_cleanpass/ + disparity/ (FlyingThings3D, Driving, Monkaa)",
    "kitti2012": "[training/]image_0/ + image_1/ [+ disp_occ/, disp_noc/]",
    "kitti2015": "[training/]image_2/ + image_3/ [+ disp_occ_0/, disp_noc_0/]",
    "middlebury2014": "im0.png + im1.png + disp0GT.pfm + calib.txt with vmin/vmax",
    "eth3d": "im0.png + im1.png + disp0GT.pfm or disp0.pfm (+ calib.txt without vmin/vmax)",
    "middlebury2005_2006": "view1.png + view5.png + disp1.png",
    "middlebury2001": "imL.png + imR.png + groundtruth.png, or im2.ppm + im6.ppm + disp2.pgm",
    "middlebury2003": "im2.png + im6.png + disp2.png (teddy, cones)",
    "list": "a .txt file of 'left right [disparity]' lines",
}

_CLASSES: dict[str, type[StereoDataset]] = {
    "sceneflow": SceneFlow,
    "kitti2012": Kitti2012,
    "kitti2015": Kitti2015,
    "middlebury2014": Middlebury2014,
    "eth3d": ETH3DStereo,
    "middlebury2005_2006": Middlebury2006,
    "middlebury2001": Middlebury2001,
    "middlebury2003": Middlebury2003,
    "list": ListFileDataset,
}


def detect_layout(path: str | os.PathLike) -> str | None:
    """The family whose layout ``path`` itself has (a key of :data:`LAYOUTS`), or None."""
    p = Path(path)
    if p.is_file():
        return "list" if p.suffix.lower() in (".txt", ".list") and p.name != "calib.txt" else None
    if not p.is_dir():
        return None
    frames = (p / "frames_cleanpass").is_dir() or (p / "frames_finalpass").is_dir()
    if frames and (p / "disparity").is_dir():
        return "sceneflow"
    if Kitti2012.split_folder(p) is not None:
        return "kitti2012"
    if Kitti2015.split_folder(p) is not None:
        return "kitti2015"
    if (p / "im0.png").is_file() and (p / "im1.png").is_file():
        calib = p / "calib.txt"
        if calib.is_file():
            return "middlebury2014" if is_middlebury2014_calib(calib) else "eth3d"
        if (p / "disp0.pfm").is_file() or "eth3d" in str(p).lower() or "two_view" in str(p).lower():
            return "eth3d"
        return "middlebury2014"
    if all((p / n).is_file() for n in ("view1.png", "view5.png", "disp1.png")):
        return "middlebury2005_2006"
    layout = match_middlebury_v2(p)
    if layout is not None:
        if p.name.lower() in SCALES_2003 or layout[0] == "im2.png":
            return "middlebury2003"
        return "middlebury2001"
    return None


def open_layout(path: str | os.PathLike, family: str) -> StereoDataset:
    """Open ``path`` as ``family`` (a key of :data:`LAYOUTS`)."""
    if family not in _CLASSES:
        raise DatasetError(f"unknown dataset family {family!r} (known: {', '.join(_CLASSES)})")
    if family == "sceneflow" and not (Path(path) / "frames_cleanpass").is_dir():
        return SceneFlow(path, pass_name="final")
    return _CLASSES[family](path)


def find_datasets(path: str | os.PathLike, max_depth: int = 3) -> tuple[list[StereoDataset], list[str]]:
    """Every dataset at or below ``path`` (up to ``max_depth`` folder levels), and the problems met.

    Returns:
        (datasets, problems): a folder that looks like a layout but fails to open is reported in
        ``problems`` (one line each) instead of stopping the search; folders that match no layout
        are skipped silently.
    """
    p = Path(path)
    family = detect_layout(p)
    if family is not None:
        try:
            return [open_layout(p, family)], []
        except DatasetError as exc:
            return [], [str(exc)]
    if not p.is_dir() or max_depth <= 0:
        return [], []
    datasets: list[StereoDataset] = []
    problems: list[str] = []
    for sub in sorted(q for q in p.iterdir() if q.is_dir() and not q.name.startswith(".")):
        d, e = find_datasets(sub, max_depth - 1)
        datasets += d
        problems += e
    return datasets, problems


def open_datasets(
    paths: list[str | os.PathLike], max_depth: int = 3
) -> tuple[list[StereoDataset], list[str]]:
    """:func:`find_datasets` over several paths; raises :class:`DatasetError` when a path holds none.

    Raises:
        DatasetError: a path does not exist, or nothing under it matches a known layout.
    """
    datasets: list[StereoDataset] = []
    problems: list[str] = []
    for path in paths:
        p = Path(path)
        if not p.exists():
            raise DatasetError(f"{p}: no such file or folder")
        d, e = find_datasets(p, max_depth)
        if not d and not e:
            raise DatasetError(
                f"{p}: no stereo dataset recognised (searched {max_depth} folder levels). Expected one of: "
                + "; ".join(f"{k}: {v}" for k, v in LAYOUTS.items())
            )
        if not d:
            raise DatasetError("; ".join(e))
        datasets += d
        problems += e
    return datasets, problems
