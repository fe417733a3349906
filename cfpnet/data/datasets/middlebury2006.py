"""Middlebury 2005 and 2006 scenes, third size: ``view1.png``/``view5.png``, ``disp1.png`` (value / 3).

``disp5.png`` (right-view ground truth, match at ``x + d`` in view1) gives a left-right-check
non-occlusion mask. ``dmin.txt`` holds an integer disparity offset in FULL-size pixels: the images
were cropped, so it is *not* added to the disparities a matcher sees; it is needed only to convert
disparity to depth (``d_full = d_third * 3 + dmin``). It is reported in ``meta`` as ``dmin_full_px``
and, divided by the size factor (3), ``dmin_px``.
"""

from __future__ import annotations

import os
from collections.abc import Callable

from cfpnet.data.datasets.base import SceneFiles, StereoDataset, scene_folders
from cfpnet.errors import DatasetError

FILES = ("view1.png", "view5.png", "disp1.png")


class Middlebury2006(StereoDataset):
    """Middlebury 2005/2006 scenes (a scene folder or a folder of them), third size by default.

    Args:
        scale: disparity divisor of the stored values (3 for ThirdSize, 2 HalfSize, 1 FullSize).
    """

    family = "middlebury2005_2006"

    def __init__(
        self, root: str | os.PathLike, scale: float = 3.0, transform: Callable[[dict], dict] | None = None
    ) -> None:
        super().__init__(root, transform)
        self.scale = float(scale)
        folders = scene_folders(
            self.root,
            lambda p: all((p / n).is_file() for n in FILES),
            "Middlebury 2005/2006",
            " + ".join(FILES),
        )
        for folder in folders:
            extra: dict = {}
            dmin_file = folder / "dmin.txt"
            if dmin_file.is_file():
                text = dmin_file.read_text().split()
                try:
                    dmin = int(text[0])
                except (IndexError, ValueError) as exc:
                    raise DatasetError(
                        f"{dmin_file}: expected one integer (disparity offset), got {text[:3]}"
                    ) from exc
                extra = {"dmin_full_px": dmin, "dmin_px": dmin / self.scale}
            right_gt = folder / "disp5.png"
            self.scenes.append(
                SceneFiles(
                    name=folder.name,
                    left=folder / "view1.png",
                    right=folder / "view5.png",
                    disparity=folder / "disp1.png",
                    disparity_right=right_gt if right_gt.is_file() else None,
                    extra=extra,
                )
            )

    def disparity_scale(self, scene: SceneFiles) -> float:
        return self.scale
