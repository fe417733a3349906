"""The mirrored pair (cfpnet.data.mirror): a real scene seen from the other camera, exact ground truth."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from cfpnet.data.mirror import MirroredScenes, mirrored_datasets, mirrored_pair

MIDDLEBURY = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "middlebury2005_2006"


def _warp_error(sample: dict, sign: float = 1.0) -> float:
    """Mean |left(x) - right(x - sign * d)| (grey levels, RGB mean) over the non-occluded pixels."""
    left = sample["left"].numpy().transpose(1, 2, 0).astype(np.float32)
    right = sample["right"].numpy().transpose(1, 2, 0).astype(np.float32)
    d = sample["disparity"].numpy()
    noc = sample["masks"]["noc"].numpy()
    h, w = d.shape
    mx = (np.arange(w)[None] - sign * np.nan_to_num(d)).astype(np.float32)
    my = np.repeat(np.arange(h, dtype=np.float32)[:, None], w, axis=1)
    warped = cv2.remap(right, mx, my, cv2.INTER_LINEAR)
    return float(np.abs(warped - left).mean(axis=-1)[noc].mean())


def test_mirrored_pair_of_a_generated_scene_is_exact():
    """A textured pair with a step in disparity: the mirrored pair's right view warped by its ground
    truth gives its left view exactly, on every pixel that is visible in both."""
    rng = np.random.default_rng(0)
    h, w = 8, 64
    tex = rng.uniform(0, 255, size=(h, w + 40)).astype(np.float32)
    d_left = np.where(np.arange(w) < 32, 4.0, 9.0)[None].repeat(h, 0).astype(np.float32)
    left = np.stack([tex[:, 20 + x] for x in range(w)], axis=1)  # left(x) = tex(20 + x)
    right = np.empty_like(left)
    d_right = np.full((h, w), np.nan, np.float32)
    for xr in range(w):  # right(xr) = left(xr + d) for the nearer of the surfaces that land there
        cands = [xl for xl in range(w) if xl - d_left[0, xl] == xr]
        if cands:
            xl = max(cands, key=lambda x: d_left[0, x])
            right[:, xr] = left[:, xl]
            d_right[:, xr] = d_left[0, xl]
        else:
            right[:, xr] = tex[:, 20 + xr]
    as_t = lambda a: torch.from_numpy(np.repeat(a[None], 3, axis=0))  # noqa: E731
    nl, nr, disp, noc = mirrored_pair(as_t(left), as_t(right), d_left, d_right)
    assert nl.shape == (3, h, w) and disp.shape == (h, w)
    ys, xs = np.nonzero(noc)
    assert len(xs) > 0.8 * h * w
    xr = (xs - disp[ys, xs]).astype(int)
    np.testing.assert_array_equal(nl[0].numpy()[ys, xs], nr[0].numpy()[ys, xr])
    assert not noc[~np.isfinite(disp)].any()


@pytest.mark.skipif(not MIDDLEBURY.is_dir(), reason="../shared/data/middlebury2005_2006 is not present")
def test_mirrored_middlebury_scene_is_consistent_with_its_ground_truth():
    from cfpnet.data.datasets.middlebury2006 import Middlebury2006
    from stereopipe.evaluate import iter_loaders

    ds = Middlebury2006(MIDDLEBURY)
    mirrored = MirroredScenes(ds)
    assert len(mirrored) == len(ds)  # every scene here has disp5.png
    labels = [label for label, _ in iter_loaders([mirrored])]
    assert labels[0] == f"middlebury2005_2006/{ds.scenes[0].name}~mirrored"
    sample, original = mirrored[0], ds[0]
    assert sample["left"].shape == original["left"].shape and sample["meta"]["mirrored"]
    np.testing.assert_array_equal(sample["left"].numpy(), original["right"].numpy()[..., ::-1])
    right_way, wrong_way = _warp_error(sample), _warp_error(sample, -1.0)
    assert right_way < 1.5 * _warp_error(original) and right_way < 0.2 * wrong_way
    assert 0.7 < sample["masks"]["noc"].numpy().mean() <= sample["valid"].numpy().mean()
    with pytest.raises(IndexError):
        mirrored[len(mirrored)]
    # a ConcatDataset counts part by part; what is not a StereoDataset is left out
    concat = torch.utils.data.ConcatDataset([ds, ds])
    found = mirrored_datasets([concat, [original], MirroredScenes(ds)])
    assert [len(m) for m in found] == [len(ds), len(ds)] and all(m.dataset is ds for m in found)
