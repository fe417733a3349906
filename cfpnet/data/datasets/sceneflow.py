"""SceneFlow (FlyingThings3D, Driving, Monkaa) in the layout of the official downloads.

Each sub-dataset unpacks into ``frames_cleanpass/`` (or ``frames_finalpass/``) and ``disparity/``
with the same relative paths below them::

    FlyingThings3D: frames_cleanpass/TRAIN/A/0000/left/0006.png   disparity/TRAIN/A/0000/left/0006.pfm
    Driving:        frames_cleanpass/35mm_focallength/scene_forwards/fast/left/0001.png
                    disparity/35mm_focallength/scene_forwards/fast/left/0001.pfm
    Monkaa:         frames_cleanpass/a_rain_of_stones_x2/left/0000.png
                    disparity/a_rain_of_stones_x2/left/0000.pfm

``root`` is a folder holding ``frames_<pass>pass/`` and ``disparity/``, or a folder of such folders
(e.g. ``SceneFlow/{FlyingThings3D,Driving,Monkaa}``). Images are PNG (or WebP); disparity PFM, positive,
left-view. The right-view disparity (``.../right/NNNN.pfm``) gives a left-right-check ``noc`` mask.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from cfpnet.data.datasets.base import SceneFiles, StereoDataset
from cfpnet.errors import DatasetError

IMAGE_SUFFIXES = (".png", ".webp")
SUBSETS = ("FlyingThings3D", "Driving", "Monkaa")


def subset_of(rel: Path) -> str:
    """Which SceneFlow sub-dataset a frame path (relative to ``frames_*pass``) belongs to."""
    parts = rel.parts
    if parts and parts[0] in ("TRAIN", "TEST"):
        return "FlyingThings3D"
    if parts and parts[0].endswith("mm_focallength"):
        return "Driving"
    return "Monkaa"


def sceneflow_roots(root: Path, pass_name: str = "clean") -> list[Path]:
    """Folders at or one level below ``root`` that hold ``frames_<pass>pass/`` and ``disparity/``."""
    frames = f"frames_{pass_name}pass"

    def ok(p: Path) -> bool:
        return (p / frames).is_dir() and (p / "disparity").is_dir()

    if ok(root):
        return [root]
    return sorted(p for p in root.iterdir() if p.is_dir() and ok(p)) if root.is_dir() else []


class SceneFlow(StereoDataset):
    """SceneFlow frames with PFM ground truth.

    Args:
        pass_name: ``"clean"`` or ``"final"`` (render pass).
        split: for FlyingThings3D, ``"TRAIN"``, ``"TEST"`` or None for both; the other subsets have none.
        subsets: which of FlyingThings3D, Driving, Monkaa to keep (default all found).
    """

    family = "sceneflow"

    def __init__(
        self,
        root: str | os.PathLike,
        pass_name: str = "clean",
        split: str | None = None,
        subsets: tuple[str, ...] = SUBSETS,
        transform: Callable[[dict], dict] | None = None,
    ) -> None:
        super().__init__(root, transform)
        if pass_name not in ("clean", "final"):
            raise DatasetError(f"SceneFlow pass must be 'clean' or 'final', got {pass_name!r}")
        frames = f"frames_{pass_name}pass"
        roots = sceneflow_roots(self.root, pass_name)
        if not roots:
            raise DatasetError(
                f"{self.root}: not a SceneFlow folder: expected {frames}/ and disparity/ in it or in its "
                f"sub-folders (e.g. {frames}/TRAIN/A/0000/left/0006.png with "
                "disparity/TRAIN/A/0000/left/0006.pfm)"
            )
        for base in roots:
            for dirpath, dirnames, filenames in os.walk(base / frames):
                dirnames.sort()
                d = Path(dirpath)
                if d.name != "left":
                    continue
                rel_dir = d.parent.relative_to(base / frames)
                subset = subset_of(rel_dir)
                if subset not in subsets or (
                    split is not None and subset == "FlyingThings3D" and rel_dir.parts[0] != split
                ):
                    continue
                for fname in sorted(filenames):
                    left = d / fname
                    if left.suffix.lower() not in IMAGE_SUFFIXES:
                        continue
                    right = d.parent / "right" / fname
                    disp = base / "disparity" / rel_dir / "left" / (left.stem + ".pfm")
                    disp_r = base / "disparity" / rel_dir / "right" / (left.stem + ".pfm")
                    if not right.is_file():
                        raise DatasetError(f"{right}: missing right image for {left}")
                    if not disp.is_file():
                        raise DatasetError(
                            f"{disp}: missing disparity for {left} (expected disparity/{rel_dir}/left/)"
                        )
                    self.scenes.append(
                        SceneFiles(
                            name=f"{base.name}/{rel_dir.as_posix()}/{left.stem}",
                            left=left,
                            right=right,
                            disparity=disp,
                            disparity_right=disp_r if disp_r.is_file() else None,
                            extra={"subset": subset, "pass": pass_name},
                        )
                    )
        if not self.scenes:
            raise DatasetError(
                f"{self.root}: SceneFlow folders found but no left/*.png frames under {frames}/"
            )
