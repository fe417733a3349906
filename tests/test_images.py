"""Image reading and sequence pairing."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stereopipe.errors import InputError
from stereopipe.images import pair_sequences, read_image


def test_read_image_rgb_order_and_gray_replication(tmp_path):
    bgr = np.zeros((4, 5, 3), np.uint8)
    bgr[..., 2] = 255  # red in OpenCV's BGR order
    cv2.imwrite(str(tmp_path / "red.png"), bgr)
    rgb = read_image(tmp_path / "red.png")
    assert rgb.shape == (4, 5, 3) and rgb.dtype == np.uint8
    assert (rgb[..., 0] == 255).all() and (rgb[..., 1:] == 0).all()

    gray = (np.arange(20, dtype=np.uint16).reshape(4, 5) * 3000).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "g16.png"), gray)
    g = read_image(tmp_path / "g16.png")
    assert g.shape == (4, 5, 3)
    assert (g[..., 0] == g[..., 2]).all()
    assert g[-1, -1, 0] == 19 * 3000 // 257


def test_read_image_errors(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_image(tmp_path / "missing.png")
    (tmp_path / "bad.png").write_bytes(b"not an image")
    with pytest.raises(InputError, match="not an image file of a supported format"):
        read_image(tmp_path / "bad.png")
    with pytest.raises(InputError, match="directory"):
        read_image(tmp_path)


def test_pair_sequences_dirs_and_globs(tmp_path):
    for side in ("L", "R"):
        (tmp_path / side).mkdir()
        for i in range(3):
            cv2.imwrite(str(tmp_path / side / f"{i:04d}.png"), np.zeros((2, 2), np.uint8))
    pairs = pair_sequences(str(tmp_path / "L"), str(tmp_path / "R"))
    assert [p[0].name for p in pairs] == ["0000.png", "0001.png", "0002.png"]
    assert all(a.name == b.name for a, b in pairs)
    assert len(pair_sequences(str(tmp_path / "L" / "*.png"), str(tmp_path / "R" / "*.png"))) == 3
    (tmp_path / "R" / "0002.png").unlink()
    with pytest.raises(InputError, match="same number"):
        pair_sequences(str(tmp_path / "L"), str(tmp_path / "R"))
    with pytest.raises(InputError, match="matches no files"):
        pair_sequences(str(tmp_path / "L" / "*.jpg"), str(tmp_path / "R" / "*.jpg"))
