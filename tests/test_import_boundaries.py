"""Package boundaries at import time, checked in fresh interpreters, and info = process rectification."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calib.io import save_calibration
from calib.model import StereoCalibration
from calib.summary import rig_summary

HEAVY = ("torch", "open3d", "kornia")


def loaded_after(code: str) -> dict:
    """Run ``code`` in a fresh interpreter; return its stdout (JSON) and the top-level modules it loaded."""
    probe = (
        "import json, sys\n"
        f"{code}\n"
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})), file=sys.stderr)\n"
    )
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    return {"stdout": res.stdout, "modules": set(json.loads(res.stderr.strip().splitlines()[-1]))}


def run_cli(*argv: str) -> str:
    """Python code running the ``stereopipe`` entry point with ``argv`` and keeping it from exiting."""
    return (
        "from stereopipe.cli import main\n"
        f"try:\n    main({list(argv)!r})\nexcept SystemExit as e:\n    assert not e.code, e"
    )


def distorted_rig() -> StereoCalibration:
    K = np.array([[610.0, 0, 322.5], [0, 608.0, 236.0], [0, 0, 1]])
    r = 0.012
    R = np.array([[np.cos(r), 0, np.sin(r)], [0, 1, 0], [-np.sin(r), 0, np.cos(r)]])
    return StereoCalibration(
        K1=K, D1=np.array([-0.2, 0.05, 1e-3, -5e-4, 0.0]), K2=K, D2=np.array([-0.18, 0.04, 0, 0, 0.0]),
        R=R, T=np.array([-0.12, 0.001, 0.002]), image_size=(640, 480),
    )  # fmt: skip


def test_import_calib_loads_neither_torch_nor_opencv() -> None:
    modules = loaded_after("import calib, calib.summary, calib.rectification")["modules"]
    assert not modules & {"torch", "cv2", "open3d", "kornia", "stereopipe", "cfpnet"}, sorted(modules)


def test_help_loads_no_torch_or_open3d() -> None:
    modules = loaded_after(run_cli("--help"))["modules"]
    assert not modules & set(HEAVY), sorted(modules & set(HEAVY))


def test_info_loads_no_torch_or_open3d(tmp_path: Path) -> None:
    path = tmp_path / "rig.yaml"
    save_calibration(distorted_rig(), path)
    out = loaded_after(run_cli("info", str(path), "--json"))
    assert not out["modules"] & set(HEAVY), sorted(out["modules"] & set(HEAVY))
    assert json.loads(out["stdout"])["rectified"]["focal_px"] > 0


@pytest.mark.parametrize("alpha", [0.0, 1.0, -1.0])
def test_info_reports_the_rectification_process_uses(alpha: float) -> None:
    from stereopipe.rectify.stage import Rectifier

    calib = distorted_rig()
    rect = rig_summary(calib, alpha=alpha)["rectified"]
    geometry = Rectifier(alpha=alpha).geometry(calib)
    assert rect["focal_px"] == geometry.focal  # the same implementation: equal, not close
    assert (rect["cx"], rect["cy"], rect["doffs_px"]) == (geometry.cx, geometry.cy, geometry.doffs)
    assert rect["vertical"] == geometry.vertical


def test_info_json_is_strict(tmp_path: Path) -> None:
    # doffs = 0 and DMIN = 0: z_max is infinite, written as null (not the non-JSON "Infinity").
    path = tmp_path / "rig.yaml"
    save_calibration(distorted_rig(), path)
    out = loaded_after(run_cli("info", str(path), "--json", "--disparity-range", "0", "64"))["stdout"]
    doc = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert doc["depth_range"]["z_max"] is None and doc["depth_range"]["z_min"] > 0


def test_info_error_is_one_line_without_torch(tmp_path: Path) -> None:
    bad = tmp_path / "calib.txt"
    bad.write_text("cam0=[1 0 0; 0 1 0; 0 0 1]\ncam1=[1 0 0; 0 1 0; 0 0 1]\nbaseline=oops\n")
    probe = (
        "import sys\nfrom stereopipe.cli import main\n"
        f"try:\n    main(['info', {str(bad)!r}])\nexcept SystemExit as e:\n    code = e.code\n"
        "print(code, sorted(m for m in ('torch', 'open3d') if m in sys.modules))\n"
    )
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert res.stdout.split() == ["1", "[]"], res.stdout + res.stderr
    assert res.stderr.count("\n") == 1 and "stereopipe: error:" in res.stderr and "baseline" in res.stderr
