"""Stereo datasets with one return convention (see :mod:`cfpnet.data.datasets.base`)."""

from cfpnet.data.datasets.base import SceneFiles, StereoDataset, stereo_collate, to_float
from cfpnet.data.datasets.eth3d import ETH3DStereo
from cfpnet.data.datasets.kitti import Kitti2012, Kitti2015
from cfpnet.data.datasets.list_file import ListFileDataset
from cfpnet.data.datasets.middlebury2001 import Middlebury2001, Middlebury2003
from cfpnet.data.datasets.middlebury2006 import Middlebury2006
from cfpnet.data.datasets.middlebury2014 import Middlebury2014
from cfpnet.data.datasets.sceneflow import SceneFlow

__all__ = [
    "ETH3DStereo",
    "Kitti2012",
    "Kitti2015",
    "ListFileDataset",
    "Middlebury2001",
    "Middlebury2003",
    "Middlebury2006",
    "Middlebury2014",
    "SceneFiles",
    "SceneFlow",
    "StereoDataset",
    "stereo_collate",
    "to_float",
]
