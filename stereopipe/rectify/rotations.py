"""Batched rotation helpers for rectification: half rotations and axis-angle exponentials."""

from __future__ import annotations

import torch


def skew(v: torch.Tensor) -> torch.Tensor:
    """``B x 3`` vectors to ``B x 3 x 3`` cross-product matrices ``[v]_x``."""
    z = torch.zeros_like(v[:, 0])
    return torch.stack(
        [
            torch.stack([z, -v[:, 2], v[:, 1]], -1),
            torch.stack([v[:, 2], z, -v[:, 0]], -1),
            torch.stack([-v[:, 1], v[:, 0], z], -1),
        ],
        -2,
    )


def axis_angle_to_matrix(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula: unit ``B x 3`` axes and ``B`` angles (radians) to ``B x 3 x 3`` rotations."""
    Kx = skew(axis)
    s, c = torch.sin(angle)[:, None, None], torch.cos(angle)[:, None, None]
    eye = torch.eye(3, dtype=axis.dtype, device=axis.device).expand_as(Kx)
    return eye + s * Kx + (1 - c) * (Kx @ Kx)


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """``B x 3 x 3`` rotations to ``B x 4`` unit quaternions (w, x, y, z) with w >= 0.

    Uses the largest of the four diagonal combinations as pivot, so it is accurate for every angle.
    """
    r = R
    t = torch.stack(
        [
            1 + r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2],
            1 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2],
            1 - r[:, 0, 0] + r[:, 1, 1] - r[:, 2, 2],
            1 - r[:, 0, 0] - r[:, 1, 1] + r[:, 2, 2],
        ],
        -1,
    )  # B x 4: 4w^2, 4x^2, 4y^2, 4z^2
    a = r[:, 2, 1] - r[:, 1, 2]  # 4wx
    b = r[:, 0, 2] - r[:, 2, 0]  # 4wy
    c = r[:, 1, 0] - r[:, 0, 1]  # 4wz
    d = r[:, 1, 0] + r[:, 0, 1]  # 4xy
    e = r[:, 0, 2] + r[:, 2, 0]  # 4xz
    f = r[:, 2, 1] + r[:, 1, 2]  # 4yz
    cand = torch.stack(
        [
            torch.stack([t[:, 0], a, b, c], -1),
            torch.stack([a, t[:, 1], d, e], -1),
            torch.stack([b, d, t[:, 2], f], -1),
            torch.stack([c, e, f, t[:, 3]], -1),
        ],
        1,
    )  # B x 4 (pivot) x 4
    pivot = t.argmax(-1)
    idx = torch.arange(R.shape[0], device=R.device)
    q = cand[idx, pivot] / (2 * torch.sqrt(t[idx, pivot].clamp_min(0)))[:, None]
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[:, :1] < 0, -q, q)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """``B x 4`` unit quaternions (w, x, y, z) to ``B x 3 x 3`` rotations."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def half_rotation(R: torch.Tensor) -> torch.Tensor:
    """``B x 3 x 3`` rotations to the rotations by half the angle about the same axis.

    Equals ``Rodrigues(0.5 * Rodrigues(R))`` for angles below pi; ``half_rotation(R)^2 = R``.
    """
    q = matrix_to_quaternion(R)
    h = torch.cat([1 + q[:, :1], q[:, 1:]], -1)
    return quaternion_to_matrix(h / h.norm(dim=-1, keepdim=True))
