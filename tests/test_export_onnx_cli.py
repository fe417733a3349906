"""``stereopipe export-onnx``: the shipped network as an ONNX file that onnxruntime runs, with its metadata."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

ort = pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")

import torch  # noqa: E402

import cfpnet  # noqa: E402
from stereopipe.cli import main  # noqa: E402
from stereopipe.cli.export_onnx import METADATA_KEYS, sample_pair  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")

H, W = 64, 96  # small: the export and its check take a few seconds on the shared CPU


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        main(argv)
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def shipped() -> cfpnet.CFPNet:
    return cfpnet.load("default")


def props(path: Path) -> dict[str, str]:
    return {p.key: p.value for p in onnx.load(str(path)).metadata_props}


def test_export_runs_in_onnxruntime_and_matches_torch(tmp_path: Path, capsys, shipped) -> None:
    import torch

    path = tmp_path / "models" / "cfpnet.onnx"  # the folder is created
    code, out, err = run(["export-onnx", "--height", str(H), "--width", str(W), "--dynamic", "-o", str(path)],
                         capsys)
    assert code == 0, err
    assert err == ""  # no tracer or exporter chatter reaches the user
    assert "max |disparity difference|" in out and "onnxruntime" in out
    assert sorted(p.name for p in path.parent.iterdir()) == ["cfpnet.onnx"]  # no temporary left over

    meta = props(path)
    assert tuple(meta) == METADATA_KEYS
    assert meta["max_disparity"] == str(shipped.config.max_disparity) == "192"
    assert json.loads(meta["mean"]) == shipped.metadata["normalisation"]["mean"]
    assert json.loads(meta["std"]) == shipped.metadata["normalisation"]["std"]
    assert meta["input_layout"].startswith("NCHW") and meta["dynamic_batch"] == "true"
    assert (meta["input_height"], meta["input_width"], meta["input_dtype"]) == (str(H), str(W), "float32")
    assert cfpnet.CFPNetConfig.from_dict(json.loads(meta["cfpnet_config"])) == shipped.config
    assert len(meta["weights_sha256"]) == 64

    # an independent run of the file: batch 2 through the dynamic batch axis, two different pairs
    left, right = sample_pair(2, H, W, shift=9, seed=5)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["left", "right"]
    disp, conf = sess.run(["disparity", "confidence"], {"left": left.numpy(), "right": right.numpy()})
    radius = shipped.metadata.get("regression_radius")
    kw = {} if radius is None else {"regression_radius": radius}
    with torch.no_grad():
        ref_d, ref_c = shipped(left, right, return_confidence=True, confidence_radius=2, **kw)
    assert disp.shape == conf.shape == (2, H, W)
    assert float(ref_d.std()) > 0.1  # a non-trivial disparity map
    np.testing.assert_allclose(disp, ref_d.numpy(), atol=1e-3)
    np.testing.assert_allclose(conf, ref_c.numpy(), atol=1e-4)


def test_failed_check_writes_nothing_and_keeps_the_old_file(tmp_path: Path, capsys) -> None:
    path = tmp_path / "cfpnet.onnx"
    path.write_bytes(b"old")
    code, _, err = run(["export-onnx", "--height", "32", "--width", "64", "--dtype", "float16",
                        "--tolerance", "1e-9", "-o", str(path)], capsys)
    assert code == 1
    assert err.startswith("stereopipe: error:") and "differs from PyTorch" in err and err.count("\n") == 1
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["cfpnet.onnx"]


@pytest.mark.parametrize("case", ["folder", "weights"])
def test_user_errors_are_one_line(tmp_path: Path, capsys, case: str) -> None:
    argv = ["export-onnx", "-o", str(tmp_path)] if case == "folder" else [
        "export-onnx", "--weights", str(tmp_path / "missing.safetensors"), "-o", str(tmp_path / "m.onnx")]
    code, _, err = run(argv, capsys)
    assert code == 1 and err.startswith("stereopipe: error:") and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_help_lists_the_command(capsys) -> None:
    code, out, _ = run(["--help"], capsys)
    assert code == 0 and "export-onnx" in out
    code, out, _ = run(["export-onnx", "--help"], capsys)
    assert code == 0 and "--dynamic" in out and "--opset" in out and "metadata" in out


def test_weights_that_make_nan_fail_the_check(tmp_path: Path, capsys, shipped) -> None:
    """The check compared with max(0.0, nan) == 0.0: an all-NaN network passed with "0 px"."""
    from cfpnet.checkpoint import save_checkpoint

    model = copy.deepcopy(shipped)
    with torch.no_grad():
        next(p for p in model.parameters() if p.dim() > 1).fill_(float("nan"))
    weights = save_checkpoint(tmp_path / "nan", model)
    out = tmp_path / "nan.onnx"
    code, _, err = run(["export-onnx", "--height", "32", "--width", "64", "--weights", str(weights),
                        "-o", str(out)], capsys)
    assert code == 1 and "non-finite values" in err and err.count("\n") == 1, err
    assert not out.exists()
