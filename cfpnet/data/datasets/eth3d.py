"""ETH3D two-view scenes: ``im0.png``, ``im1.png``, ``disp0GT.pfm`` (or ``disp0.pfm``), ``calib.txt``.

The official download keeps the ground truth (``disp0GT.pfm``, ``mask0nocc.png``) in a sibling tree,
``two_view_training_gt/<scene>/``; both that and ground truth inside the scene folder are accepted.
``+inf`` = no ground truth (about half the pixels: laser scans are sparse). ``calib.txt``'s ``ndisp``
is the image width (no useful bound), so evaluation derives the search range from elsewhere.
"""

from __future__ import annotations

from cfpnet.data.datasets.middlebury2014 import _TwoViewPFM


class ETH3DStereo(_TwoViewPFM):
    """ETH3D low-resolution two-view scenes (a scene folder or a folder of them)."""

    family = "eth3d"
    layout = "ETH3D two-view"
