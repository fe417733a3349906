"""The shipping flow of scripts/ship_weights.py: fp16 package weights, `stereopipe eval` of that file,
the validation record that `--method auto` reads, and `eval --fusion`."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

import cfpnet
from cfpnet.checkpoint import read_checkpoint_metadata, save_checkpoint
from cfpnet.config import CFPNetConfig
from stereopipe.cli import cli
from stereopipe.matchers.select import select_matcher
from tests.conftest import data_path

ROOT = Path(__file__).resolve().parents[1]
TINY = CFPNetConfig(max_disparity=32, width=0.25, blocks=(1, 2, 1))


def _script():
    spec = importlib.util.spec_from_file_location("ship_weights", ROOT / "scripts" / "ship_weights.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_ship_evaluate_record_and_auto(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    scene = data_path("middlebury2001", "tsukuba")
    weights = tmp_path / "weights"
    monkeypatch.setenv("CFPNET_WEIGHTS_DIR", str(weights))
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "run" / "step_0000010", cfpnet.build(TINY), metadata={"iterations": 10})
    ship = _script()
    ship.main(["--out-dir", str(weights), "ship", str(ckpt)])
    shipped = weights / "default.safetensors"
    meta = read_checkpoint_metadata(shipped)
    assert meta["storage_dtype"] == "float16" and meta["iterations"] == 10 and "validation" not in meta
    # without a record, auto keeps SGM and says why
    _, reason = select_matcher("auto")
    assert reason.startswith("sgm:") and "no validation record" in reason

    outs = {}
    for name, args in {"cfpnet": ["--method", "cfpnet", "--no-fusion"], "fusion": ["--method", "cfpnet", "--fusion"],
                       "sgm": ["--method", "sgm"]}.items():
        outs[name] = tmp_path / f"eval_{name}"
        res = CliRunner().invoke(cli, ["eval", *args, "--no-error-maps", "-o", str(outs[name]), str(scene)])
        assert res.exit_code == 0, res.output
    fused = json.loads((outs["fusion"] / "metrics.json").read_text())
    assert fused["method"] == "threshold-fusion"

    ship.main(["--out-dir", str(weights), "record", "--cfpnet", str(outs["cfpnet"]), "--sgm", str(outs["sgm"]),
               "--fusion", str(outs["fusion"]), "--command", "stereopipe eval ..."])
    v = read_checkpoint_metadata(shipped)["validation"]
    net = json.loads((outs["cfpnet"] / "metrics.json").read_text())["scenes"][0]["bad-2_all"]
    sgm = json.loads((outs["sgm"] / "metrics.json").read_text())["scenes"][0]["bad-2_all"]
    assert v["scenes"] == ["middlebury2001/tsukuba"] and v["metric"] == "bad-2_all"
    assert v["cfpnet_mean"] == pytest.approx(net) and v["sgm_mean"] == pytest.approx(sgm)
    assert v["fusion_mean"] == pytest.approx(fused["scenes"][0]["bad-2_all"])
    assert set(v["tables"]) == {"CFP-Net", "SGM", "fusion"}
    # an untrained network is far worse than SGM on a real scene: the record makes auto keep SGM
    assert net > sgm
    _, reason = select_matcher("auto")
    assert reason.startswith("sgm:") and "do not beat SGM" in reason
    # the rewrite kept the tensors: the shipped model is still the fp16-rounded checkpoint
    a = cfpnet.load(str(shipped)).state_dict()
    b = cfpnet.load(str(ckpt)).state_dict()
    for k in a:
        if a[k].is_floating_point():
            torch.testing.assert_close(a[k], b[k].half().float(), rtol=0, atol=0)


def test_record_refuses_mismatched_or_missing_evaluations(tmp_path: Path) -> None:
    ship = _script()
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "c", cfpnet.build(TINY))
    ship.main(["--out-dir", str(tmp_path / "w"), "ship", str(ckpt)])
    with pytest.raises(SystemExit, match="metrics.json not found"):
        ship.main(["--out-dir", str(tmp_path / "w"), "record", "--cfpnet", str(tmp_path / "none"),
                   "--sgm", str(tmp_path / "none")])
    a, b = tmp_path / "a", tmp_path / "b"
    for folder, scene in ((a, "x"), (b, "y")):
        folder.mkdir()
        (folder / "metrics.json").write_text(json.dumps(
            {"invalid_as_bad": True, "scenes": [{"family": "f", "scene": scene, "bad-2_all": 0.1}]}))
    with pytest.raises(SystemExit, match="different scenes"):
        ship.main(["--out-dir", str(tmp_path / "w"), "record", "--cfpnet", str(a), "--sgm", str(b)])


def test_ship_stores_how_the_weights_search(tmp_path: Path) -> None:
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "run" / "final", cfpnet.build(TINY), metadata={"iterations": 1})
    ship = _script()
    for mode in ("adaptive", "full"):
        out = tmp_path / mode
        ship.main(["--out-dir", str(out), "ship", "--search-bins", mode, str(ckpt)])
        assert read_checkpoint_metadata(out / "default.safetensors")["search_bins"] == mode
    ship.main(["--out-dir", str(tmp_path / "plain"), "ship", str(ckpt)])
    assert read_checkpoint_metadata(tmp_path / "plain" / "default.safetensors")["search_bins"] == "full"


def test_ship_stores_the_regression_window_or_drops_an_inherited_one(tmp_path: Path) -> None:
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "run" / "final", cfpnet.build(TINY), metadata={"regression_radius": 7})
    ship = _script()
    ship.main(["--out-dir", str(tmp_path / "win"), "ship", "--regression-radius", "4", str(ckpt)])
    assert read_checkpoint_metadata(tmp_path / "win" / "default.safetensors")["regression_radius"] == 4
    ship.main(["--out-dir", str(tmp_path / "plain"), "ship", str(ckpt)])
    assert "regression_radius" not in read_checkpoint_metadata(tmp_path / "plain" / "default.safetensors")


def test_ship_stores_the_sub_pixel_refinement_or_drops_an_inherited_one(tmp_path: Path) -> None:
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "run" / "final", cfpnet.build(TINY), metadata={"subpixel": "cost"})
    ship = _script()
    ship.main(["--out-dir", str(tmp_path / "sub"), "ship", "--subpixel", "cost", str(ckpt)])
    assert read_checkpoint_metadata(tmp_path / "sub" / "default.safetensors")["subpixel"] == "cost"
    ship.main(["--out-dir", str(tmp_path / "plain"), "ship", str(ckpt)])
    assert "subpixel" not in read_checkpoint_metadata(tmp_path / "plain" / "default.safetensors")
