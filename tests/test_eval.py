"""stereopipe.evaluate and `stereopipe eval` on real Middlebury scenes with the SGM matcher."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cfpnet.data.datasets import ETH3DStereo, Kitti2015, Middlebury2001, Middlebury2003
from stereopipe.cli.app import cli
from stereopipe.evaluate import choose_max_disparity, evaluate, format_table, write_report
from stereopipe.matchers import MatchResult, make_matcher
from tests.conftest import EXAMPLE, data_path


class OracleMatcher:
    """Returns the ground truth it was given (to check the bookkeeping end to end)."""

    name = "oracle"

    def __init__(self, samples: list[dict]) -> None:
        self.gts = [s["disparity"].numpy() for s in samples]
        self.calls: list[int | None] = []

    def match(self, left, right, geometry=None, max_disparity=None) -> MatchResult:
        self.calls.append(max_disparity)
        gt = self.gts[len(self.calls) - 1]
        return MatchResult(np.nan_to_num(gt, nan=0.0), np.ones_like(gt))


class NoMatchMatcher:
    name = "nothing"

    def match(self, left, right, geometry=None, max_disparity=None) -> MatchResult:
        nan = np.full(left.shape[:2], np.nan, np.float32)
        return MatchResult(nan, np.zeros_like(nan))


@pytest.fixture(scope="module")
def middlebury_v2() -> list[dict]:
    ds = Middlebury2001(data_path("middlebury2001"))
    return [ds[i] for i in range(len(ds)) if ds.scenes[i].name in ("tsukuba", "venus")]


def test_oracle_and_empty_matchers(middlebury_v2: list[dict]) -> None:
    oracle = OracleMatcher(middlebury_v2)
    rep = evaluate(oracle, middlebury_v2)
    assert [r["scene"] for r in rep.rows] == ["tsukuba", "venus"]
    assert oracle.calls == [16, 32]  # tsukuba ndisp 16; venus ndisp 20 rounded up to 16s
    for r in rep.rows:
        assert r["epe_noc"] == 0 and r["bad-0.5_all"] == 0 and r["d1_noc"] == 0 and r["density_all"] == 1
    empty = evaluate(NoMatchMatcher(), middlebury_v2)
    assert all(r["bad-2_noc"] == 1 and r["density_noc"] == 0 and math.isnan(r["epe_noc"]) for r in empty.rows)
    lenient = evaluate(NoMatchMatcher(), middlebury_v2, invalid_as_bad=False)
    assert all(math.isnan(r["bad-2_noc"]) for r in lenient.rows)


def test_sgm_on_middlebury(middlebury_v2: list[dict], tmp_path: Path) -> None:
    rep = evaluate(make_matcher("sgm"), middlebury_v2, out_dir=tmp_path)
    for r in rep.rows:
        # a working SGM on these easy 2001 scenes: few bad pixels, mostly dense
        assert r["bad-2_noc"] < 0.15 and r["epe_noc"] < 1.5 and r["density_noc"] > 0.8, r
        assert r["bad-2_all"] >= r["bad-2_noc"] - 0.01  # occluded pixels are harder
        assert (tmp_path / "error_maps" / "middlebury2001" / f"{r['scene']}.png").is_file()
    assert rep.mean["bad-2_noc"] == pytest.approx(np.mean([r["bad-2_noc"] for r in rep.rows]))
    table = format_table(rep)
    assert "tsukuba" in table and "MEAN (2)" in table and "noc" in table
    csv_path, json_path = write_report(rep, tmp_path)
    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    assert [r["scene"] for r in rows] == ["tsukuba", "venus", "mean", "mean"]
    doc = json.loads(json_path.read_text())
    assert doc["mean"]["bad-2_noc"] == pytest.approx(rep.mean["bad-2_noc"])


def test_max_disparity_choice() -> None:
    teddy = Middlebury2003(data_path("middlebury2003"))[0]
    assert choose_max_disparity(teddy) == (64, "ndisp")  # v2 evaluation's 60, rounded up to 16s
    eth = ETH3DStereo(data_path("eth3d"))[0]  # calib ndisp = image width: no bound
    assert choose_max_disparity(eth) == (32, "ground-truth range")  # 1.1 * 20.0 + 1 -> 32
    assert choose_max_disparity(Kitti2015(data_path("kitti2015"))[0]) == (192, "family default")
    assert choose_max_disparity(teddy, 100) == (112, "max_disparity")


def test_cli_eval(tmp_path: Path) -> None:
    scene = data_path("middlebury2001", "tsukuba")
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["eval", "--method", "sgm", "-o", str(out), str(scene)])
    assert res.exit_code == 0, res.output
    assert "tsukuba" in res.output and "MEAN (1)" in res.output
    assert (out / "metrics.csv").is_file() and (out / "metrics.json").is_file()
    assert (out / "error_maps" / "middlebury2001" / "tsukuba.png").is_file()


def test_cli_eval_errors(tmp_path: Path) -> None:
    res = CliRunner().invoke(cli, ["eval", "--method", "sgm", str(tmp_path / "missing")])
    assert res.exit_code != 0 and "no such file or folder" in res.output
    (tmp_path / "empty").mkdir()
    res = CliRunner().invoke(cli, ["eval", "--method", "sgm", str(tmp_path / "empty")])
    assert res.exit_code != 0 and "no stereo dataset recognised" in res.output and "kitti2012" in res.output
    assert "Traceback" not in res.output


def test_broken_scene_is_skipped_and_reported(tmp_path: Path) -> None:
    src = data_path("middlebury2014_q", "Teddy")
    broken = tmp_path / "Teddy"
    broken.mkdir()
    for f in ("im0.png", "disp0GT.pfm", "calib.txt", "mask0nocc.png"):
        (broken / f).write_bytes((src / f).read_bytes())
    (broken / "im1.png").write_bytes(b"not a png")
    scene = data_path("middlebury2001", "tsukuba")
    res = CliRunner().invoke(
        cli, ["eval", "--method", "sgm", "-o", str(tmp_path / "out"), str(scene), str(broken)]
    )
    assert res.exit_code == 0, res.output
    assert "failed: middlebury2014/Teddy" in res.output and "not an image file of a supported format" in res.output
    assert "MEAN (1)" in res.output and "1 scene(s) failed" in res.output
    res = CliRunner().invoke(cli, ["eval", "--method", "sgm", "-o", str(tmp_path / "out2"), str(broken)])
    assert res.exit_code != 0 and "no scene could be evaluated" in res.output
    assert not (tmp_path / "out2" / "metrics.csv").exists()


def test_a_scene_whose_ground_truth_has_no_valid_pixel_is_an_error(tmp_path: Path) -> None:
    """It used to give an empty table, NaN means and exit 0."""
    from cfpnet.data.disparity_io import write_pfm

    gt = tmp_path / "nan.pfm"
    write_pfm(gt, np.full((375, 450), np.nan, np.float32))
    listing = tmp_path / "list.txt"
    listing.write_text(f"{EXAMPLE / 'im0.png'} {EXAMPLE / 'im1.png'} {gt}\n")
    res = CliRunner().invoke(cli, ["eval", "--method", "sgm", "-o", str(tmp_path / "out"), str(listing)])
    assert res.exit_code != 0 and "the ground truth has no valid pixel" in res.output, res.output
    assert "no scene could be evaluated" in res.output and not (tmp_path / "out" / "metrics.csv").exists()
