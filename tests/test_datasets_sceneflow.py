"""SceneFlow on a tiny tree laid out like the official downloads, and the generic list file."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from cfpnet.data.datasets import ListFileDataset, SceneFlow
from cfpnet.data.detect import detect_layout, open_datasets
from cfpnet.data.disparity_io import write_kitti_png, write_pfm
from cfpnet.errors import DatasetError

H, W = 24, 40

# (sub-dataset folder, frame folder relative to frames_cleanpass, frame stem)
FRAMES = [
    ("FlyingThings3D", "TRAIN/A/0000", "0006"),
    ("FlyingThings3D", "TEST/B/0001", "0010"),
    ("Driving", "35mm_focallength/scene_forwards/fast", "0001"),
    ("Monkaa", "a_rain_of_stones_x2", "0000"),
]


def _frame(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A left image, right image, left and right disparity of a fronto-parallel pair with a step."""
    disp = np.where(np.arange(W)[None, :] < W // 2, 3.0, 6.0).astype(np.float32).repeat(H, 0)
    left = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    right = np.zeros_like(left)
    disp_r = np.full((H, W), np.inf, np.float32)
    for x in range(W):
        xr = x - int(disp[0, x])
        if xr >= 0:
            right[:, xr] = left[:, x]
            disp_r[:, xr] = disp[0, x]
    return left, right, disp, disp_r


def make_tree(root: Path) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    truth = {}
    for sub, rel, stem in FRAMES:
        left, right, disp, disp_r = _frame(rng)
        for view, img, d in (("left", left, disp), ("right", right, disp_r)):
            (root / sub / "frames_cleanpass" / rel / view).mkdir(parents=True, exist_ok=True)
            (root / sub / "disparity" / rel / view).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(root / sub / "frames_cleanpass" / rel / view / f"{stem}.png"), img[:, :, ::-1])
            write_pfm(root / sub / "disparity" / rel / view / f"{stem}.pfm", d)
        truth[f"{sub}/{rel}/{stem}"] = disp
    return truth


def test_sceneflow_tree(tmp_path: Path) -> None:
    truth = make_tree(tmp_path)
    ds = SceneFlow(tmp_path)
    assert sorted(s.name for s in ds.scenes) == sorted(truth)
    subsets = {s.name: s.extra["subset"] for s in ds.scenes}
    assert subsets["FlyingThings3D/TRAIN/A/0000/0006"] == "FlyingThings3D"
    assert subsets["Driving/35mm_focallength/scene_forwards/fast/0001"] == "Driving"
    assert subsets["Monkaa/a_rain_of_stones_x2/0000"] == "Monkaa"
    for i in range(len(ds)):
        s = ds[i]
        np.testing.assert_array_equal(s["disparity"].numpy(), truth[s["meta"]["name"]])
        # left-right check: the first 3 columns leave the right view, and the 3 background columns left of
        # the step are hidden in the right view by the nearer (d = 6) half
        noc = s["masks"]["noc"].numpy()
        assert not noc[:, :3].any() and noc[:, 3 : W // 2 - 3].all() and noc[:, W // 2 :].all()
        assert not noc[:, W // 2 - 3 : W // 2].any()
    assert len(SceneFlow(tmp_path, split="TRAIN", subsets=("FlyingThings3D",))) == 1
    assert detect_layout(tmp_path / "Monkaa") == "sceneflow"
    found, _ = open_datasets([tmp_path])
    assert sum(len(d) for d in found) == 4


def test_sceneflow_missing_disparity(tmp_path: Path) -> None:
    make_tree(tmp_path)
    (tmp_path / "Monkaa" / "disparity" / "a_rain_of_stones_x2" / "left" / "0000.pfm").unlink()
    with pytest.raises(DatasetError, match="missing disparity"):
        SceneFlow(tmp_path / "Monkaa")


def test_list_file(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    left, right, disp, _ = _frame(rng)
    cv2.imwrite(str(tmp_path / "l.png"), left)
    cv2.imwrite(str(tmp_path / "r.png"), right)
    write_kitti_png(tmp_path / "d.png", disp)
    (tmp_path / "pairs.txt").write_text("# left right disparity\nl.png r.png d.png\n\nl.png r.png\n")
    ds = ListFileDataset(tmp_path / "pairs.txt")
    assert len(ds) == 2
    np.testing.assert_allclose(ds[0]["disparity"].numpy(), disp)
    assert not ds[1]["valid"].any()
    assert detect_layout(tmp_path / "pairs.txt") == "list"
    (tmp_path / "bad.txt").write_text("l.png missing.png\n")
    with pytest.raises(DatasetError, match=r"bad.txt:1: no such file .*missing.png"):
        ListFileDataset(tmp_path / "bad.txt")
