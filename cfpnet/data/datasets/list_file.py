"""A stereo dataset from a text file of ``left right [disparity]`` lines.

Paths are relative to the list file's folder (or absolute); blank lines and lines starting with
``#`` are skipped. Disparity files may be PFM, KITTI uint16 PNG, ``.npy``, or 8-bit PNG/PGM with
``disparity_scale``. Lines without a disparity give all-NaN ground truth.
"""

from __future__ import annotations

import os
import shlex
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cfpnet.data.datasets.base import SceneFiles, StereoDataset
from cfpnet.data.disparity_io import read_disparity
from cfpnet.errors import DatasetError


class ListFileDataset(StereoDataset):
    """Pairs listed in a text file (see the module docstring).

    Args:
        disparity_scale: divisor of 8-bit disparity images (e.g. 4 for Middlebury 2003); PFM, KITTI
            PNG and ``.npy`` files need none.
    """

    family = "list"

    def __init__(
        self,
        path: str | os.PathLike,
        disparity_scale: float | None = None,
        transform: Callable[[dict], dict] | None = None,
    ) -> None:
        super().__init__(path, transform)
        self.scale = disparity_scale
        p = Path(path)
        if not p.is_file():
            raise DatasetError(f"{p}: no such list file (expected lines 'left right [disparity]')")
        try:
            lines = p.read_text().splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise DatasetError(f"{p}: cannot read as a text list file ({exc})") from exc
        for n, line in enumerate(lines, 1):
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            fields = shlex.split(line)
            if len(fields) not in (2, 3):
                raise DatasetError(f"{p}:{n}: expected 'left right [disparity]', got {len(fields)} fields")
            files = [Path(f) if Path(f).is_absolute() else p.parent / f for f in fields]
            for f in files:
                if not f.is_file():
                    raise DatasetError(f"{p}:{n}: no such file {f}")
            self.scenes.append(
                SceneFiles(
                    name=f"{n:05d}_{files[0].stem}",
                    left=files[0],
                    right=files[1],
                    disparity=files[2] if len(files) == 3 else None,
                    extra={"list_line": n},
                )
            )
        if not self.scenes:
            raise DatasetError(f"{p}: list file has no 'left right [disparity]' lines")

    def disparity_scale(self, scene: SceneFiles) -> float:
        return 1.0 if self.scale is None else float(self.scale)

    def read_gt(self, path: Path, scene: SceneFiles) -> np.ndarray:
        # no default scale: an 8-bit disparity image without ``disparity_scale`` is an error, not "/1"
        return read_disparity(path, scale=self.scale)
