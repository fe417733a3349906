"""The weights shipped in cfpnet/weights/: they load, explain themselves, drive `auto`, and run the
bundled example through `stereopipe process --method cfpnet` with no --weights flag."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import cfpnet
from cfpnet.data.disparity_io import read_disparity
from cfpnet.hub import WEIGHTS_DIR, available_weights
from stereopipe.cli import cli
from stereopipe.matchers.select import fusion_helps, select_matcher
from tests.conftest import EXAMPLE

#: the real scenes the shipped weights were validated on and never trained on (configs/train/default_weights.yaml)
HELD_OUT_FAMILIES = {"middlebury2001", "middlebury2003", "middlebury2014", "eth3d", "kitti2015"}


@pytest.fixture(autouse=True)
def package_weights(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("CFPNET_WEIGHTS_DIR", raising=False)


def test_default_weights_are_shipped_and_explain_themselves() -> None:
    assert "default" in available_weights(), f"no default.safetensors in {WEIGHTS_DIR}"
    model = cfpnet.load("default")
    meta = model.metadata
    assert meta["storage_dtype"] == "float16"
    assert meta["iterations"] > 0 and meta["training_data"]
    assert sum(p.numel() for p in model.parameters()) == 975_360  # cfpnet_slim()
    v = meta["validation"]
    assert v["metric"] == "bad-2_all" and v["lower_is_better"]
    families = {s.split("/")[0] for s in v["scenes"]}
    assert families == HELD_OUT_FAMILIES and len(v["scenes"]) == 17
    # the held-out families are not among the training data
    trained = json.dumps(meta["training_data"]).lower()
    assert not any(f in trained for f in HELD_OUT_FAMILIES)
    assert v["cfpnet_mean"] == pytest.approx(np.mean(list(v["cfpnet"].values())))
    # auto follows the records: the learned fusion's first (tests/test_fusion.py), then the network's own
    _, reason = select_matcher("auto")
    if not reason.startswith("fusion:"):
        assert reason.startswith("cfpnet:" if v["cfpnet_mean"] < v["sgm_mean"] else "sgm:"), reason


def test_process_bundled_example_with_shipped_weights(tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["process", str(EXAMPLE / "calib.txt"), str(EXAMPLE / "im0.png"),
                                   str(EXAMPLE / "im1.png"), "--method", "cfpnet", "-o", str(out)])
    assert res.exit_code == 0, res.output
    report = json.loads((out / "report.json").read_text())
    text = json.dumps(report)
    # fusion with SGM is on by default exactly when the weights' own validation record shows it helps
    expected = "threshold-fusion" if fusion_helps(cfpnet.load("default").metadata)[0] else "cfpnet"
    assert report["method"] == expected and "default.safetensors" in text
    disp = read_disparity(out / "disparity.pfm")
    gt = read_disparity(EXAMPLE / "disp0GT.pfm")
    ok = np.isfinite(gt) & np.isfinite(disp)
    assert ok.mean() > 0.8
    # a trained network: most pixels within 3 px of the ground truth (an untrained one gets ~5 %)
    assert (np.abs(disp[ok] - gt[ok]) < 3).mean() > 0.7
    assert (out / "cloud.ply").stat().st_size > 0
