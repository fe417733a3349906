"""Size of a CFP-Net from its configuration alone, by arithmetic (nothing is built or allocated).

Used to refuse an untrusted configuration (a checkpoint header) before any module exists; the counts
equal ``count_parameters(build(cfg))`` exactly (``tests/test_cfpnet_model.py`` checks it).
"""

from __future__ import annotations

from cfpnet.config import CFPNetConfig


def _convbn(cin: int, cout: int, kernel: int, dims: int) -> int:
    """Bias-free conv (or transposed conv) + BN affine: ``cin*cout*k^dims + 2*cout``."""
    return cin * cout * kernel**dims + 2 * cout


def _stage(cin: int, cout: int, blocks: int) -> int:
    """A ResidualStage: BasicBlocks (the first strided, with a 1x1 downsample) + 3x3 strided shortcut."""
    first = _convbn(cin, cout, 3, 2) + _convbn(cout, cout, 3, 2) + _convbn(cin, cout, 1, 2)
    rest = (blocks - 1) * 2 * _convbn(cout, cout, 3, 2)
    return first + rest + _convbn(cin, cout, 3, 2)


def feature_parameters(cfg: CFPNetConfig) -> int:
    """Parameters of ``feature_extraction`` (backbone, pyramid, head)."""
    c1, c2, c3, cb = cfg.channels(32), cfg.channels(64), cfg.channels(128), cfg.channels(32)
    n1, n2, n3 = cfg.blocks
    backbone = (_convbn(3, c1, 3, 2) + _stage(c1, c1, n1) + _stage(c1, c2, n2) + _stage(c2, c3, n3)
                + _convbn(c1, c1, 3, 2))
    levels = len(cfg.pool_sizes)
    level = 0
    if cfg.pyramid in ("cfsp", "aspp"):
        level += _convbn(c3, cb, 3, 2) + _convbn(cb, cb, 3, 2)
    if cfg.pyramid in ("cfsp", "spp"):
        level += _convbn(c3, cb, 1, 2)
    fuse = _convbn(2 * cb, cb, 3, 2) + cb * cb if cfg.pyramid == "cfsp" else 0
    c_mid, c_out = cfg.channels(128), cfg.channels(32)
    head = _convbn(c1 + c2 + c3 + levels * cb, c_mid, 3, 2) + c_mid * c_out
    return backbone + levels * level + fuse + head


def aggregation_parameters(cfg: CFPNetConfig) -> int:
    """Parameters of ``aggregation`` (encoder, both paths, fusion, upsampling)."""
    c, c2 = cfg.channels(32), cfg.channels(64)
    c_volume = 2 * cfg.channels(32)
    encoder = (_convbn(c_volume, c, 3, 3) + 2 * _convbn(c, c, 3, 3) + 2 * _convbn(c, c, 3, 3)
               + _convbn(c, c2, 3, 3) + _convbn(c2, c2, 3, 3) + 2 * _convbn(c2, c2, 3, 3))
    paths = 0
    for k in (3, 5):
        paths += (_convbn(c, c, 3, 3) + _convbn(c2, c2, k, 3) + _convbn(c2, c, k, 3) + _convbn(c, c, k, 3)
                  + _convbn(4 * c, c2, 3, 3) + c2 * c * 27 + c)
        if cfg.keep_unused:
            paths += _convbn(c, c, k, 3)
    fusion = _convbn(2 * c, c, 3, 3)
    upsample = _convbn(c, c, 3, 3) + _convbn(c, 1, 3, 3) if cfg.upsampling == "deconv" else c
    return encoder + paths + fusion + upsample


def parameter_count(cfg: CFPNetConfig) -> int:
    """Number of parameter scalars of ``CFPNet(cfg)`` (buffers excluded)."""
    return feature_parameters(cfg) + aggregation_parameters(cfg)

