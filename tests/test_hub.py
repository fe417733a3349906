"""``hubconf.py``: ``torch.hub.load`` on the local clone gives the shipped network."""

from __future__ import annotations

import runpy

import pytest
import torch

import cfpnet
from cfpnet.errors import CFPNetError
from cfpnet.hub import NoWeightsError
from tests.conftest import REPO

pytestmark = pytest.mark.usefixtures("one_thread")


def test_hubconf_declares_its_dependencies_and_entry_points() -> None:
    hubconf = runpy.run_path(str(REPO / "hubconf.py"))
    assert hubconf["dependencies"] == ["torch", "safetensors"]
    assert callable(hubconf["cfpnet"]) and callable(hubconf["cfpnet_paper"])


def test_hub_cfpnet_is_the_shipped_network() -> None:
    model = torch.hub.load(str(REPO), "cfpnet", source="local")
    shipped = cfpnet.load("default")
    assert not model.training and model.config == shipped.config
    assert model.metadata == shipped.metadata
    g = torch.Generator().manual_seed(0)
    left, right = torch.randn(1, 3, 48, 80, generator=g), torch.randn(1, 3, 48, 80, generator=g)
    with torch.no_grad():
        assert torch.equal(model(left, right), shipped(left, right))


def test_hub_untrained_and_paper_builds() -> None:
    slim = torch.hub.load(str(REPO), "cfpnet", source="local", pretrained=False, max_disparity=64)
    assert slim.config.max_disparity == 64 and cfpnet.count_parameters(slim) == 975_360
    paper = torch.hub.load(str(REPO), "cfpnet_paper", source="local")
    assert cfpnet.count_parameters(paper) == 4_532_738 and paper.config.max_disparity == 192


def test_hub_refuses_what_cannot_be() -> None:
    with pytest.raises(NoWeightsError, match="no pretrained weights"):
        torch.hub.load(str(REPO), "cfpnet_paper", source="local", pretrained=True)
    with pytest.raises(CFPNetError, match="pretrained=False"):
        torch.hub.load(str(REPO), "cfpnet", source="local", max_disparity=192)
