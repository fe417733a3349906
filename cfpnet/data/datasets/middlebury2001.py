"""Middlebury 2001 and 2003 scenes: 8-bit disparity images divided by a per-scene scale.

Layouts accepted in a scene folder (names as the Middlebury pages and the v2 evaluation ship them):

- v2 evaluation: ``imL.png``, ``imR.png``, ``groundtruth.png`` (+ ``nonocc.png``, ``all.png`` masks, 255 =
  in the region; ``disp6.*`` right-view ground truth where present);
- original 2001: ``im2.ppm``, ``im6.ppm``, ``disp2.pgm`` (+ ``disp6.pgm``);
- original 2001 tsukuba: ``scene1.row3.col3.ppm``, ``scene1.row3.col4.ppm``, ``truedisp.row3.col3.pgm``;
- 2003 quarter size: ``im2.png``, ``im6.png``, ``disp2.png`` (+ ``disp6.png``).

Scale (disparity = value / scale, 0 = unknown): tsukuba 16, the other 2001 scenes 8, 2003 (teddy,
cones) 4. The scale is chosen by scene name; an unknown name needs ``scale=``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from cfpnet.data.datasets.base import SceneFiles, StereoDataset, scene_folders
from cfpnet.errors import DatasetError

#: Disparity scale of each known scene (folder name, lower case).
SCALES_2001 = {
    "tsukuba": 16,
    "venus": 8,
    "sawtooth": 8,
    "barn1": 8,
    "barn2": 8,
    "bull": 8,
    "poster": 8,
    "map": 8,
}
SCALES_2003 = {"teddy": 4, "cones": 4}
#: Disparity search bounds (number of disparities) the Middlebury v2 evaluation uses.
NDISP = {"tsukuba": 16, "venus": 20, "teddy": 60, "cones": 60}

# (left, right, left GT, right GT or None)
LAYOUTS: tuple[tuple[str, str, str, str | None], ...] = (
    ("imL.png", "imR.png", "groundtruth.png", None),
    ("im2.ppm", "im6.ppm", "disp2.pgm", "disp6.pgm"),
    ("scene1.row3.col3.ppm", "scene1.row3.col4.ppm", "truedisp.row3.col3.pgm", None),
    ("im2.png", "im6.png", "disp2.png", "disp6.png"),
)
EXPECTED = (
    "imL.png + imR.png + groundtruth.png, im2.ppm + im6.ppm + disp2.pgm, or im2.png + im6.png + disp2.png"
)


def match_layout(folder: Path) -> tuple[str, str, str, str | None] | None:
    """The first of :data:`LAYOUTS` whose left, right and ground-truth files are all in ``folder``."""
    for layout in LAYOUTS:
        if all((folder / n).is_file() for n in layout[:3]):
            return layout
    return None


class _MiddleburyScaled(StereoDataset):
    known_scales: dict[str, int] = {}

    def __init__(
        self,
        root: str | os.PathLike,
        scale: float | None = None,
        transform: Callable[[dict], dict] | None = None,
    ) -> None:
        super().__init__(root, transform)
        self._scale_override = scale
        folders = scene_folders(
            self.root, lambda p: match_layout(p) is not None, f"Middlebury {self.family[-4:]}", EXPECTED
        )
        for folder in folders:
            left, right, gt, gt_right = match_layout(folder)  # type: ignore[misc]
            name = folder.name
            if scale is None and name.lower() not in self.known_scales:
                raise DatasetError(
                    f"{folder}: unknown {self.family} scene '{name}': its disparity scale is not known "
                    f"(known: {', '.join(f'{k} /{v}' for k, v in self.known_scales.items())}); pass scale="
                )
            masks = {}
            for region, fname in (("noc", "nonocc.png"), ("all", "all.png")):
                if (folder / fname).is_file():
                    masks[region] = (folder / fname, (255,))
            right_gt = folder / gt_right if gt_right else None
            if left == "imL.png":  # v2 evaluation folders keep the right-view GT under its 2001 name
                right_gt = next(
                    (folder / n for n in ("disp6.pgm", "disp6.png") if (folder / n).is_file()), None
                )
            self.scenes.append(
                SceneFiles(
                    name=name,
                    left=folder / left,
                    right=folder / right,
                    disparity=folder / gt,
                    disparity_right=right_gt if right_gt is not None and right_gt.is_file() else None,
                    masks=masks,
                    extra={"ndisp": NDISP.get(name.lower())},
                )
            )

    def disparity_scale(self, scene: SceneFiles) -> float:
        if self._scale_override is not None:
            return float(self._scale_override)
        return float(self.known_scales[scene.name.lower()])


class Middlebury2001(_MiddleburyScaled):
    """Middlebury 2001 scenes (tsukuba /16; venus, sawtooth, barn1/2, bull, poster, map /8)."""

    family = "middlebury2001"
    known_scales = SCALES_2001


class Middlebury2003(_MiddleburyScaled):
    """Middlebury 2003 quarter-size scenes (teddy, cones; disparity = value / 4)."""

    family = "middlebury2003"
    known_scales = SCALES_2003
