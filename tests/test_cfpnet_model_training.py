"""CFP-Net training behaviour: gradients reach every parameter; a tiny model overfits one pair."""

from __future__ import annotations

import pytest
import torch

from cfpnet import build, disparity_loss

pytestmark = pytest.mark.usefixtures("one_thread")


def _tiny(**kw):
    torch.manual_seed(0)
    cfg = dict(max_disparity=32, width=0.25, blocks=(1, 1, 1), dilations=((8, 1), (4, 1), (2, 2), (1, 1)),
               pool_sizes=(16, 8, 4, 2))
    cfg.update(kw)
    return build(cfg)


def shifted_pair(h: int = 32, w: int = 48, seed: int = 3):
    """A random texture and its exact shifted copy: disparity 5 px in the top half, 11 px below.

    left(x) = T(x), right(x) = T(x + d(y)), so right(x - d) = left(x) exactly (integer shifts per row).
    """
    g = torch.Generator().manual_seed(seed)
    tex = torch.nn.functional.avg_pool2d(torch.rand(1, 3, h, w + 16, generator=g), 3, 1, 1) * 4 - 2
    disp = torch.where(torch.arange(h).view(h, 1) < h // 2, 5.0, 11.0).expand(h, w).clone()
    right = torch.stack([tex[..., y, int(disp[y, 0]): int(disp[y, 0]) + w] for y in range(h)], dim=-2)
    return tex[..., :w].contiguous(), right, disp[None]


def test_gradient_reaches_every_parameter() -> None:
    for upsampling in ("deconv", "trilinear"):
        model = _tiny(upsampling=upsampling).train()
        left, right, gt = shifted_pair()
        loss = disparity_loss(model(left, right), gt, "below_max", max_disparity=32)
        loss.backward()
        for name, p in model.named_parameters():
            assert p.grad is not None, name
            assert torch.isfinite(p.grad).all(), name
            assert p.grad.abs().sum() > 0, name


def test_tiny_model_overfits_one_pair() -> None:
    model = _tiny()
    left, right, gt = shifted_pair()
    mask = torch.zeros_like(gt, dtype=torch.bool)
    mask[..., 12:] = True  # columns x >= d have a match
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = epe = loss_now = None
    for step in range(300):
        model.train()
        loss = disparity_loss(model(left, right), gt, mask)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = loss.item() if first is None else first
        loss_now = loss.item()
        if step % 5 == 4 and loss_now < first / 10:
            model.eval()
            with torch.no_grad():
                epe = (model(left, right) - gt)[mask].abs().mean().item()
            if epe < 1.0:
                break
    assert loss_now < first / 10, (first, loss_now)
    assert epe is not None and epe < 1.0, epe
