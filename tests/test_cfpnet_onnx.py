"""ONNX export smoke test: the exported CFP-Net runs in onnxruntime and matches PyTorch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cfpnet import build

ort = pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")


pytestmark = pytest.mark.usefixtures("one_thread")


class _Wrapper(torch.nn.Module):
    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, left: torch.Tensor, right: torch.Tensor):
        return self.model(left, right, return_confidence=True)


@pytest.mark.parametrize("fast", [True, False])
def test_onnx_export_matches_pytorch(tmp_path, fast: bool) -> None:
    # the exporter always traces the plain modules; with fast=True PyTorch's reference is the fast path
    torch.manual_seed(3)  # an initialisation whose untrained output is well spread
    model = build(max_disparity=32, width=0.25, blocks=(1, 1, 1), dilations=((8, 1), (4, 1), (2, 2), (1, 1)),
                  pool_sizes=(16, 8, 4, 2)).eval()
    model.fast = fast
    with torch.no_grad():
        model.aggregation.upsample.to_full[1].weight.fill_(1000.0)  # a peaked softmax: a non-trivial output
    g = torch.Generator().manual_seed(1)
    left, right = torch.randn(1, 3, 40, 70, generator=g), torch.randn(1, 3, 40, 70, generator=g)
    path = tmp_path / "cfpnet.onnx"
    with torch.no_grad():
        torch.onnx.export(_Wrapper(model).eval(), (left, right), str(path), dynamo=False, opset_version=17,
                          input_names=["left", "right"], output_names=["disparity", "confidence"])
        ref_disp, ref_conf = model(left, right, return_confidence=True)
    assert not model.training
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    disp, conf = sess.run(None, {"left": left.numpy(), "right": right.numpy()})
    assert disp.shape == (1, 40, 70)
    assert ref_disp.std() > 0.5
    np.testing.assert_allclose(disp, ref_disp.numpy(), atol=1e-3)
    np.testing.assert_allclose(conf, ref_conf.numpy(), atol=1e-4)


def test_export_leaves_the_network_in_eval_mode(tmp_path) -> None:
    # torch.onnx.export restores every submodule to the mode of the module it was given: a wrapper left
    # in training mode would switch the network's BatchNorm to batch statistics after the export
    from stereopipe.cli.export_onnx import export_model, sample_pair

    model = build(max_disparity=32, width=0.25, blocks=(1, 1, 1), dilations=((8, 1), (4, 1), (2, 2), (1, 1)),
                  pool_sizes=(16, 8, 4, 2)).eval()
    left, right = sample_pair(1, 40, 70)
    with torch.no_grad():
        before = model(left, right)
    export_model(model, tmp_path / "m.onnx", 40, 70)
    assert not any(m.training for m in model.modules())
    with torch.no_grad():
        assert torch.equal(model(left, right), before)


def test_shipped_weights_export_pads_and_crops_inside_the_graph(tmp_path) -> None:
    # 50 x 75 is no multiple of 32: the graph pads top/right and crops back as the network does
    import cfpnet
    from stereopipe.cli.export_onnx import OUTPUT_NAMES, export_model, sample_pair

    model = cfpnet.load("default")
    path = tmp_path / "shipped.onnx"
    export_model(model, path, 50, 75, metadata={"max_disparity": "96"})
    left, right = sample_pair(1, 50, 75, shift=7, seed=2)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    disp, conf = sess.run(list(OUTPUT_NAMES), {"left": left.numpy(), "right": right.numpy()})
    radius = model.metadata.get("regression_radius")  # the soft-argmin window the matcher runs them with
    kw = {} if radius is None else {"regression_radius": radius}
    with torch.no_grad():
        ref_disp, ref_conf = model(left, right, return_confidence=True, confidence_radius=2, **kw)
    assert disp.shape == (1, 50, 75)
    np.testing.assert_allclose(disp, ref_disp.numpy(), atol=1e-3)
    np.testing.assert_allclose(conf, ref_conf.numpy(), atol=1e-4)


def test_export_follows_the_weights_regression_window(tmp_path) -> None:
    from stereopipe.cli.export_onnx import OUTPUT_NAMES, build_metadata, export_model, sample_pair, verify

    torch.manual_seed(3)
    model = build(max_disparity=32, width=0.25, blocks=(1, 1, 1), dilations=((8, 1), (4, 1), (2, 2), (1, 1)),
                  pool_sizes=(16, 8, 4, 2)).eval()
    with torch.no_grad():
        model.aggregation.upsample.to_full[1].weight.fill_(1000.0)
    model.metadata = {"regression_radius": 3}
    path = tmp_path / "w.onnx"
    export_model(model, path, 40, 70)
    left, right = sample_pair(1, 40, 70, shift=5, seed=3)
    disp, _ = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(
        list(OUTPUT_NAMES), {"left": left.numpy(), "right": right.numpy()})
    with torch.no_grad():
        windowed = model(left, right, regression_radius=3).numpy()
        full = model(left, right).numpy()
    np.testing.assert_allclose(disp, windowed, atol=1e-3)
    assert np.abs(windowed - full).max() > 0.05  # the window matters on this output
    assert verify(model, path, 40, 70).max_disparity_diff < 1e-3
    assert build_metadata(model, "w", None, 40, 70, False, "float32", 17)["regression"] == (
        "soft-argmin over +-3 px around the most likely disparity")
