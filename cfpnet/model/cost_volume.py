"""Concatenation cost volume (PSMNet style) at 1/4 resolution.

``volume[:, :C, d, h, w] = left[:, :, h, w]`` and ``volume[:, C:, d, h, w] = right[:, :, h, w - d]`` for
``w >= d``; both halves are zero where ``w < d``. Built by one gather over a left-zero-padded right
feature (no Python loop over disparities, no in-place slice writes), so it traces and exports to ONNX.
"""

from __future__ import annotations

import torch


def shift_index(disparities: int, width: int, device: torch.device | None = None) -> torch.Tensor:
    """Flat LongTensor (D*W) indexing a right feature padded by D-1 zero columns on the left:
    entry (d, w) -> column ``w - d + D - 1`` of the padded map (a zero column when ``w < d``)."""
    d = torch.arange(disparities, device=device).view(-1, 1)
    w = torch.arange(width, device=device).view(1, -1)
    return (w - d + (disparities - 1)).reshape(-1)


def concat_volume(left: torch.Tensor, right: torch.Tensor, disparities: int) -> torch.Tensor:
    """B x C x H x W (twice) -> B x 2C x D x H x W concatenation volume (``D = disparities``).

    The result is laid out channels-last (``torch.channels_last_3d``: physically B x D x H x W x 2C),
    the layout the 3D convolutions run fastest in; call ``.contiguous()`` for the NCDHW layout.
    """
    b, c, h, w = left.shape
    idx = shift_index(disparities, w, left.device)
    valid = (idx >= disparities - 1).view(1, disparities, 1, w, 1).to(left.dtype)
    left_part = left.permute(0, 2, 3, 1).unsqueeze(1) * valid  # B x D x H x W x C
    padded = torch.nn.functional.pad(right, (disparities - 1, 0)).permute(0, 2, 3, 1)  # B x H x Wp x C
    shifted = padded.index_select(2, idx).view(b, h, disparities, w, c).transpose(1, 2)
    return torch.cat([left_part, shifted], dim=4).permute(0, 4, 1, 2, 3)


def concat_volume_loop(left: torch.Tensor, right: torch.Tensor, disparities: int) -> torch.Tensor:
    """Reference: the authors' loop over disparities with in-place slice writes (for tests/benchmarks)."""
    b, c, h, w = left.shape
    vol = left.new_zeros(b, 2 * c, disparities, h, w)
    for d in range(disparities):
        if d > 0:
            vol[:, :c, d, :, d:] = left[:, :, :, d:]
            vol[:, c:, d, :, d:] = right[:, :, :, :-d]
        else:
            vol[:, :c, d] = left
            vol[:, c:, d] = right
    return vol
