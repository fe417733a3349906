"""The lean path (issue 13.1): an already rectified pair with SGM runs without torch, Kornia or Open3D."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from tests.conftest import EXAMPLE, REPO

HEAVY = ("torch", "kornia", "open3d")


def _modules_after(code: str, env: dict[str, str] | None = None) -> set[str]:
    """Top-level modules loaded by ``code`` in a fresh interpreter."""
    probe = f"import json, sys\n{code}\nprint(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}})))"
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=REPO, timeout=300,
                         env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    return set(json.loads(res.stdout.strip().splitlines()[-1]))


def test_process_sgm_on_a_rectified_pair_imports_no_torch_kornia_or_open3d(tmp_path: Path) -> None:
    out = tmp_path / "out"
    argv = ["process", str(EXAMPLE / "calib.txt"), str(EXAMPLE / "im0.png"), str(EXAMPLE / "im1.png"),
            "-o", str(out), "--method", "sgm", "--mesh", "--cloud-format", "ply"]
    code = (f"from stereopipe.cli import main\ntry:\n    main({argv!r})\n"
            "except SystemExit as e:\n    assert not e.code, e")
    modules = _modules_after(code)
    assert not modules & set(HEAVY), sorted(modules & set(HEAVY))
    # nor PyYAML (a Middlebury calib.txt is not YAML) or importlib.metadata's email parser (the versions)
    assert not modules & {"yaml", "email"}, sorted(modules & {"yaml", "email"})
    report = json.loads((out / "report.json").read_text())
    assert report["method"] == "sgm" and report["cloud_points"] > 10_000 and report["mesh"]["triangles"] > 10_000
    assert report["versions"]["torch"] != "absent"  # versions come from package metadata, not imports
    assert (out / "cloud.ply").is_file() and (out / "mesh.ply").is_file()


def test_stage_and_export_modules_import_no_heavy_library() -> None:
    modules = _modules_after(
        "import stereopipe, stereopipe.rectify, stereopipe.depth, stereopipe.pointcloud, stereopipe.mesh, "
        "stereopipe.export, stereopipe.export.geometry, stereopipe.cloud, stereopipe.outputs, "
        "stereopipe.matchers, stereopipe.report"
    )
    assert not modules & set(HEAVY), sorted(modules & set(HEAVY))


def test_distorted_rig_on_the_cpu_rectifies_without_torch(tmp_path: Path) -> None:
    """A rig that needs resampling: OpenCV's maps and remap, no torch (and nothing in the maps cache:
    OpenCV builds its maps faster than they load)."""
    code = (
        "import numpy as np\n"
        "from calib.model import StereoCalibration\n"
        "from stereopipe.frame import StereoFrame\n"
        "from stereopipe.rectify import RectifyStage\n"
        "K = np.array([[300.0, 0, 80], [0, 300.0, 60], [0, 0, 1]])\n"
        "D = [-0.1, 0.01, 0, 0, 0]\n"
        "c = StereoCalibration(K, D, K, D, np.eye(3), [-0.1, 0, 0], (160, 120))\n"
        "img = np.random.default_rng(0).integers(0, 255, (120, 160, 3)).astype(np.uint8)\n"
        "f = RectifyStage()(StereoFrame(img, img.copy(), c))\n"
        "assert not f.geometry.passthrough and f.info['rectify']['backend'] == 'cv2'\n"
    )
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path)}
    env.pop("STEREOPIPE_CACHE", None)
    modules = _modules_after(code, env)
    assert not modules & set(HEAVY), sorted(modules & set(HEAVY))
    assert not (tmp_path / "stereopipe" / "maps").exists()


def test_report_versions_match_the_package_metadata() -> None:
    """The dist-info folder names give the versions ``importlib.metadata`` reads from METADATA files."""
    from importlib.metadata import version

    from stereopipe.report import _installed_versions, versions

    found = versions()
    for name in ("stereopipe", "torch", "kornia", "open3d", "numpy"):
        assert found[name] == version(name), name
    assert _installed_versions()["opencv_contrib_python_headless"] == version("opencv-contrib-python-headless")


def test_report_versions_read_dist_info_folder_names(tmp_path: Path, monkeypatch) -> None:
    import stereopipe.report as report

    for folder in ("Foo.Bar-1.2.3.dist-info", "torch-9.9.9+cu1.dist-info", "baz-0.1.egg-info", "-1.0.dist-info"):
        (tmp_path / folder).mkdir()
    monkeypatch.setattr(sys, "path", [str(tmp_path / "missing"), str(tmp_path), *sys.path])
    found = report._installed_versions()
    assert found["foo_bar"] == "1.2.3" and found["torch"] == "9.9.9+cu1"  # the first folder on sys.path wins
    assert "baz" not in found and "" not in found
    assert report._metadata_version("surely-not-installed-xyz") == "absent"
