"""SHA-256 of files: what identifies a weights file in the fusion model's record and an ONNX export's metadata."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of the file at ``path`` (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def tensors_sha256(path: str | os.PathLike[str], skip_prefix: str | None = None) -> str | None:
    """Hex SHA-256 of the tensors of a ``.safetensors`` file, blind to its metadata and to the tensors'
    names (the sorted digests of each tensor's dtype, shape and bytes): a network whose validation record
    is rewritten, or whose keys are saved in another layout, keeps it. ``skip_prefix``: leave out the
    tensors whose names start with it (a fusion file's gate). None for other files or a file
    safetensors cannot read."""
    if Path(path).suffix != ".safetensors":
        return None
    import torch
    from safetensors import SafetensorError, safe_open

    digests = []
    try:
        with safe_open(str(path), framework="pt") as f:
            for name in f.keys():
                if skip_prefix and name.startswith(skip_prefix):
                    continue
                t = f.get_tensor(name).contiguous().reshape(-1)  # 0-d tensors too
                one = hashlib.sha256(f"{t.dtype}|{tuple(f.get_slice(name).get_shape())}|".encode())
                one.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
                digests.append(one.hexdigest())
    except (SafetensorError, OSError):
        return None
    return hashlib.sha256("".join(sorted(digests)).encode()).hexdigest()


__all__ = ["file_sha256", "tensors_sha256"]
