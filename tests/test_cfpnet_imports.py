"""Package boundary: ``import cfpnet`` is a plain PyTorch package (no OpenCV, YAML, Open3D, calib, stereopipe)."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.conftest import REPO

FORBIDDEN = ("cv2", "yaml", "open3d", "calib", "stereopipe", "psutil")


def _loaded_after(statement: str) -> list[str]:
    code = (f"import json, sys\n{statement}\n"
            f"print(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}} & {set(FORBIDDEN)!r})))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_import_cfpnet_loads_no_opencv_yaml_open3d_calib_or_stereopipe() -> None:
    assert _loaded_after("import cfpnet") == []


def test_cfpnet_model_checkpoint_and_data_stay_inside_the_boundary() -> None:
    # what a plain PyTorch user touches: building, loading, saving, the memory estimate, the data
    # readers (cv2 is imported by the functions that decode images, not at import time)
    statement = ("import cfpnet, cfpnet.checkpoint, cfpnet.hub, cfpnet.memory, cfpnet.metrics, cfpnet.atomic, "
                 "cfpnet.normalise, cfpnet.data.disparity_io, cfpnet.data.synthetic, cfpnet.data.augment, "
                 "cfpnet.model.fast")
    assert _loaded_after(statement) == []
