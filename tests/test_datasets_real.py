"""Every dataset reader on the real scenes of the real data folder, checked against its MANIFEST.md table."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import data_path

from cfpnet.data.datasets import (
    ETH3DStereo,
    Kitti2012,
    Kitti2015,
    Middlebury2001,
    Middlebury2003,
    Middlebury2006,
    Middlebury2014,
    stereo_collate,
)
from cfpnet.data.detect import detect_layout, open_datasets
from cfpnet.errors import DatasetError

# MANIFEST.md family label -> our family name
FAMILY = {
    "eth3d": "eth3d",
    "kitti2012": "kitti2012",
    "kitti2015": "kitti2015",
    "mb2001": "middlebury2001",
    "mb2003": "middlebury2003",
    "mb2005_06": "middlebury2005_2006",
    "mb2014_Q": "middlebury2014",
}
ROW = re.compile(r"\| (\w+) \| (\S+) \((.+?)\) \| (\d+)x(\d+) \| ([\d.]+) \| ([\d.]+)-([\d.]+) \|")


def manifest_rows() -> dict[tuple[str, str], tuple[int, int, float, float, float]]:
    """(family, scene) -> (width, height, valid %, GT min, GT max) from MANIFEST.md's sanity table."""
    rows = {}
    for line in data_path("MANIFEST.md").read_text().splitlines():
        m = ROW.match(line)
        if m:
            key = (FAMILY[m[1]], m[2].removesuffix(".png"))
            rows[key] = (int(m[4]), int(m[5]), float(m[6]), float(m[7]), float(m[8]))
    return rows


@pytest.fixture(scope="module")
def all_samples() -> dict[tuple[str, str], dict]:
    datasets, problems = open_datasets([data_path()])
    assert problems == []
    return {(d.family, d[i]["meta"]["name"]): d[i] for d in datasets for i in range(len(d))}


def test_detection_finds_every_manifest_scene(all_samples: dict) -> None:
    rows = manifest_rows()
    assert len(rows) >= 50
    assert set(rows) <= set(all_samples)  # every scene of the table is found, under its family
    assert {family for family, _ in all_samples} == set(FAMILY.values())  # and nothing spurious


def test_sizes_valid_share_and_ranges_match_manifest(all_samples: dict) -> None:
    """Image size exact; on the manifest's region (noc mask / LR-consistent / KITTI valid) the valid share
    within 0.5 points and the GT range within 1 px (the manifest's LR check samples bilinearly)."""
    for key, (w, h, valid_pct, lo, hi) in manifest_rows().items():
        s = all_samples[key]
        assert tuple(s["left"].shape) == (3, h, w), key
        region = s["masks"].get("noc", s["masks"]["all"])
        d = s["disparity"][region].numpy()
        assert abs(100 * float(region.float().mean()) - valid_pct) < 0.5, key
        assert abs(float(d.min()) - lo) <= 1.0 and abs(float(d.max()) - hi) <= 1.0, (key, d.min(), d.max())


def test_sample_convention(all_samples: dict) -> None:
    for key, s in all_samples.items():
        assert s["left"].dtype == torch.uint8 and s["right"].shape == s["left"].shape, key
        assert s["disparity"].dtype == torch.float32 and s["disparity"].shape == s["left"].shape[1:], key
        assert torch.equal(s["valid"], torch.isfinite(s["disparity"])), key
        for name, m in s["masks"].items():
            assert not (m & ~s["valid"]).any(), (key, name)
        assert s["meta"]["family"] == key[0]


def test_middlebury_scales_and_masks() -> None:
    tsukuba = Middlebury2001(data_path("middlebury2001", "tsukuba"))[0]
    assert tsukuba["meta"]["disparity_scale"] == 16 and tsukuba["meta"]["ndisp"] == 16
    # the v2 "all" mask excludes the unknown border, the nonocc mask also the occlusions
    assert tsukuba["masks"]["noc"].sum() < tsukuba["masks"]["all"].sum() <= tsukuba["valid"].sum()
    teddy = Middlebury2003(data_path("middlebury2003"))[0]
    assert teddy["meta"]["disparity_scale"] == 4
    with pytest.raises(DatasetError, match="scale"):
        Middlebury2001(data_path("middlebury2003"))  # teddy is not a 2001 scene: scale unknown


def test_middlebury2006_dmin_is_metadata_only() -> None:
    art = Middlebury2006(data_path("middlebury2005_2006", "Art"))[0]
    assert art["meta"]["dmin_full_px"] == 200 and art["meta"]["dmin_px"] == pytest.approx(200 / 3)
    # the disparities stay the stored value / 3 (MANIFEST: 25.67-74.67 px on the LR-consistent region)
    assert float(art["disparity"][art["masks"]["noc"]].max()) == pytest.approx(74.67, abs=0.01)


def test_middlebury2014_calib_and_noc() -> None:
    ds = Middlebury2014(data_path("middlebury2014_q"))
    assert len(ds) == 10
    s = next(ds[i] for i in range(len(ds)) if ds.scenes[i].name == "Adirondack")
    assert s["meta"]["ndisp"] == 73 and s["meta"]["doffs"] == pytest.approx(53.271)
    assert s["meta"]["calibration"].endswith("calib.txt")
    assert s["meta"]["noc_source"] == "mask file mask0nocc.png"


def test_kitti_and_eth3d() -> None:
    k12 = Kitti2012(data_path("kitti2012"))
    assert len(k12) == 10 and k12[0]["meta"]["disparity_scale"] == 256
    s = k12[0]
    assert torch.equal(s["left"][0], s["left"][1])  # grey replicated to 3 channels
    k15 = Kitti2015(data_path("kitti2015", "training"))[0]
    assert "noc" not in k15["masks"]  # only disp_occ_0 was vendored
    eth = ETH3DStereo(data_path("eth3d"))[0]
    assert eth["meta"]["ndisp"] == 941 and 0.4 < eth["valid"].float().mean() < 0.6


def test_wrong_layouts_say_what_was_expected(tmp_path: Path) -> None:
    (tmp_path / "scene").mkdir()
    (tmp_path / "scene" / "im0.png").write_bytes(b"")
    with pytest.raises(DatasetError, match=r"view1.png \+ view5.png \+ disp1.png"):
        Middlebury2006(tmp_path)
    with pytest.raises(DatasetError, match="image_0/ and image_1/"):
        Kitti2012(tmp_path)
    with pytest.raises(DatasetError, match="frames_cleanpass/ and disparity/"):
        from cfpnet.data.datasets import SceneFlow

        SceneFlow(tmp_path)
    with pytest.raises(DatasetError, match="no stereo dataset recognised"):
        open_datasets([tmp_path / "scene"])
    assert detect_layout(tmp_path) is None


def test_size_mismatch_is_reported(tmp_path: Path) -> None:
    import cv2

    src = data_path("middlebury2014_q", "Teddy")
    scene = tmp_path / "Teddy"
    scene.mkdir()
    for f in ("im0.png", "disp0GT.pfm", "calib.txt"):
        (scene / f).write_bytes((src / f).read_bytes())
    cv2.imwrite(str(scene / "im1.png"), np.zeros((100, 120, 3), np.uint8))
    with pytest.raises(DatasetError, match="right image is 120x100"):
        Middlebury2014(scene)[0]


def test_collate_batches_common_masks() -> None:
    ds = Middlebury2006(data_path("middlebury2005_2006"))
    same = [ds[i] for i in range(len(ds)) if ds.scenes[i].name in ("Baby1", "Baby2")]
    batch = stereo_collate(same)
    assert batch["left"].shape == (2, 3, 370, 413) and batch["masks"]["noc"].shape == (2, 370, 413)
    assert [m["name"] for m in batch["meta"]] == ["Baby1", "Baby2"]


def test_eth3d_official_layout_with_separate_gt_tree(tmp_path: Path) -> None:
    """ETH3D download layout: two_view_training/<scene>/ with the GT in two_view_training_gt/<scene>/."""
    src = data_path("eth3d", "playground_1l")
    scene = tmp_path / "two_view_training" / "playground_1l"
    gt = tmp_path / "two_view_training_gt" / "playground_1l"
    scene.mkdir(parents=True)
    gt.mkdir(parents=True)
    for f in ("im0.png", "im1.png", "calib.txt"):
        (scene / f).write_bytes((src / f).read_bytes())
    (gt / "disp0GT.pfm").write_bytes((src / "disp0.pfm").read_bytes())
    assert detect_layout(scene) == "eth3d"
    s = ETH3DStereo(tmp_path / "two_view_training")[0]
    ref = ETH3DStereo(src)[0]
    assert s["meta"]["disparity_path"].endswith("two_view_training_gt/playground_1l/disp0GT.pfm")
    assert torch.equal(s["valid"], ref["valid"])


def test_dataset_calib_fields_come_from_the_calibration_reader(tmp_path: Path) -> None:
    # One calib.txt parser: the dataset's fields are the calibration reader's, and its errors name the file.
    from calib.io import load_calibration
    from cfpnet.data.datasets.middlebury2014 import read_middlebury_calib

    path = data_path("middlebury2014_q", "MotorcycleE", "calib.txt")  # the re-spaced copy
    fields, calib = read_middlebury_calib(path), load_calibration(path)
    np.testing.assert_array_equal(fields["cam0"], calib.K1)
    assert fields["baseline"] / 1000 == pytest.approx(calib.baseline, rel=1e-12)
    assert Middlebury2014(path.parent)[0]["meta"]["ndisp"] == calib.ndisp == int(fields["ndisp"])
    bad = tmp_path / "calib.txt"
    bad.write_text("cam0=[1 0 0; 0 1 0; 0 0 1]\nndisp=many\n")
    with pytest.raises(DatasetError, match=r"calib.txt.*ndisp"):
        read_middlebury_calib(bad)
