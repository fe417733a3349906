"""SGM defaults against plain ``StereoSGBM_create(numDisparities=N, blockSize=5)`` on real Middlebury scenes.

bad-2 counts invalid pixels as bad, over all pixels with ground truth. N is the scene's disparity
range rounded up to 16: calib.txt's ndisp for the 2014 scenes, the Middlebury v2 search ranges for
2001 (tsukuba 16, the others 20) and 2003 (teddy 60). The defaults get the same range.
"""

from __future__ import annotations

import time

import cv2
import numpy as np
from conftest import data_path

from calib.io import load_calibration
from cfpnet.data.disparity_io import read_disparity, read_pfm
from cfpnet.metrics import bad_pixel_rate, compute_metrics
from stereopipe.matchers import SGMMatcher
from stereopipe.matchers.range import round_up

OLD_SCENES = [  # (family/scene, left, right, GT, GT scale, search range)
    ("middlebury2001/tsukuba", "imL.png", "imR.png", "groundtruth.png", 16, 16),
    ("middlebury2001/venus", "imL.png", "imR.png", "groundtruth.png", 8, 20),
    ("middlebury2001/sawtooth", "im2.ppm", "im6.ppm", "disp2.pgm", 8, 20),
    ("middlebury2001/barn2", "im2.ppm", "im6.ppm", "disp2.pgm", 8, 20),
    ("middlebury2003/teddy", "im2.png", "im6.png", "disp2.png", 4, 60),
]
Q_SCENES = [
    "Adirondack",
    "ArtL",
    "Motorcycle",
    "MotorcycleE",
    "Piano",
    "PianoL",
    "Playroom",
    "Recycle",
    "Shelves",
    "Teddy",
]


def _rgb(path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, path
    return np.ascontiguousarray(img[..., ::-1])


def load_scenes() -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray, int]]:
    """(name, left RGB, right RGB, GT disparity with NaN unknown, disparity range) of every scene."""
    scenes = []
    for folder, left, right, gt, scale, ndisp in OLD_SCENES:
        p = data_path(folder)
        scenes.append(
            (folder.split("/")[1], _rgb(p / left), _rgb(p / right), read_disparity(p / gt, scale), ndisp)
        )
    for name in Q_SCENES:
        p = data_path("middlebury2014_q", name)
        ndisp = load_calibration(p / "calib.txt").ndisp
        scenes.append(
            (f"{name}-Q", _rgb(p / "im0.png"), _rgb(p / "im1.png"), read_pfm(p / "disp0GT.pfm"), ndisp)
        )
    return scenes


def plain_sgbm(left: np.ndarray, right: np.ndarray, ndisp: int) -> np.ndarray:
    raw = cv2.StereoSGBM_create(numDisparities=round_up(ndisp), blockSize=5).compute(left, right)
    d = raw.astype(np.float32) / 16.0
    d[raw < 0] = np.nan  # invalid = (minDisparity - 1) * 16 = -16
    return d


def test_defaults_no_worse_than_plain_sgbm_on_every_scene() -> None:
    scenes = load_scenes()
    matcher, unfilled = SGMMatcher(), SGMMatcher(fill_holes=False)
    rows, worse = [], []
    t0 = time.perf_counter()
    for name, left, right, gt, ndisp in scenes:
        res = matcher.match(left, right, max_disparity=ndisp)
        assert res.disparity.dtype == np.float32 and res.disparity.shape == gt.shape
        ours = compute_metrics(res.disparity, gt)
        raw = unfilled.match(left, right, max_disparity=ndisp).disparity  # the same, before hole filling
        ours_raw = compute_metrics(raw, gt)
        assert abs(ours_raw["density"] - res.info["density_lr"]) < 0.05  # GT covers nearly all pixels
        plain = compute_metrics(plain_sgbm(left, right, ndisp), gt)
        rows.append((name, plain, ours_raw, ours))
        if ours["bad-2"] > plain["bad-2"]:
            worse.append(name)
    elapsed = time.perf_counter() - t0
    print(
        f"\nbad-2 / bad-1 % (invalid = bad, all pixels with GT), EPE px, density %  ({elapsed:.1f} s)"
    )
    print(
        f"{'scene':14s} | {'plain b2':>8s} {'b1':>5s} {'dens':>5s} | {'raw b2':>6s} {'b1':>5s} {'EPE':>5s} "
        f"{'dens':>5s} | {'ours b2':>7s} {'b1':>5s} {'EPE':>5s} {'dens':>5s}"
    )
    for name, p, r, o in rows:
        print(
            f"{name:14s} | {100 * p['bad-2']:8.1f} {100 * p['bad-1']:5.1f} {100 * p['density']:5.1f} | "
            f"{100 * r['bad-2']:6.1f} {100 * r['bad-1']:5.1f} {r['epe']:5.2f} {100 * r['density']:5.1f} | "
            f"{100 * o['bad-2']:7.1f} {100 * o['bad-1']:5.1f} {o['epe']:5.2f} {100 * o['density']:5.1f}"
        )
    means = [np.mean([100 * row[i]["bad-2"] for row in rows]) for i in (1, 2, 3)]
    print(f"{'mean bad-2':14s} | {means[0]:8.1f} {'':11s} | {means[1]:6.1f} {'':17s} | {means[2]:7.1f}")
    assert not worse, f"defaults worse than plain SGBM on bad-2 on: {worse}"


def test_confidence_ranks_errors_on_a_real_scene() -> None:
    """Pixels with confidence >= 0.8 are several times more often right than the rest (Teddy 2003)."""
    _, left, right, gt, ndisp = next(s for s in load_scenes() if s[0] == "teddy")
    res = SGMMatcher().match(left, right, max_disparity=ndisp)
    c = res.confidence
    assert c.dtype == np.float32 and np.all((c >= 0) & (c <= 1))
    high = bad_pixel_rate(res.disparity, gt, 2.0, valid_mask=c >= 0.8)
    low = bad_pixel_rate(res.disparity, gt, 2.0, valid_mask=c < 0.8)
    assert high < 0.5 * low, (high, low)
