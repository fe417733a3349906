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
    torch.manual_seed(0)
    model = build(max_disparity=32, width=0.25, blocks=(1, 1, 1), dilations=((8, 1), (4, 1), (2, 2), (1, 1)),
                  pool_sizes=(16, 8, 4, 2)).eval()
    model.fast = fast
    with torch.no_grad():
        model.deconv2[1].weight.fill_(1000.0)  # a peaked softmax: a non-trivial output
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
