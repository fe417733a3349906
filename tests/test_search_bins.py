"""Searching fewer disparities than trained (cfpnet.model.search, CFPNetMatcher(adaptive_bins=...)):
the shallower volume is the same network as one built with that depth, and the matcher follows the
requested range and the weights' metadata."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import cfpnet
from cfpnet.checkpoint import save_checkpoint
from cfpnet.config import CFPNetConfig
from cfpnet.model.search import BIN_STEP, narrowed_search, search_bins
from stereopipe.matchers.cfpnet import CFPNetMatcher
from stereopipe.matchers.range import disparity_range

TRAINED = CFPNetConfig(max_disparity=96, width=0.25, blocks=(1, 2, 1))


@pytest.fixture(scope="module")
def model() -> torch.nn.Module:
    torch.manual_seed(1)
    m = cfpnet.build(TRAINED).eval()
    with torch.no_grad():  # spread the untrained output so that the maps are not constant
        m.aggregation.path_a.classif[2].bias.normal_(0, 0.5)
    return m


def pair(h: int = 40, w: int = 96, shift: int = 6) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    wide = rng.integers(0, 256, size=(h, w + shift, 3), dtype=np.uint8)
    return np.ascontiguousarray(wide[:, :w]), np.ascontiguousarray(wide[:, shift:])


def test_search_bins_rounds_up_to_the_volume_step_within_the_trained_range():
    assert BIN_STEP == 32
    assert search_bins(1, 192) == 32
    assert search_bins(32, 192) == 32
    assert search_bins(33, 192) == 64
    assert search_bins(80, 192) == 96
    assert search_bins(191.5, 192) == 192
    assert search_bins(400, 192) == 192
    assert search_bins(50, 48) == 48
    for bad in (0, -5, math.nan, math.inf):
        assert search_bins(bad, 192) == 192


def test_narrowed_volume_is_the_network_built_with_that_depth(model):
    shallow = cfpnet.build(CFPNetConfig(max_disparity=32, width=0.25, blocks=(1, 2, 1))).eval()
    shallow.load_state_dict(model.state_dict())  # the parameters do not depend on the depth
    left, right = (torch.from_numpy(x).permute(2, 0, 1)[None].float() / 255.0 for x in pair())
    with torch.inference_mode():
        full = model(left, right)
        with narrowed_search(model, 32) as cfg:
            assert cfg.max_disparity == 32 and model.config.max_disparity == 32
            narrow = model(left, right)
        want = shallow(left, right)
    assert model.config is TRAINED or model.config == TRAINED  # restored
    torch.testing.assert_close(narrow, want, rtol=1e-5, atol=1e-5)
    assert float(narrow.max()) <= 31.0 + 1e-4  # a soft-argmin over 0..31
    assert not torch.allclose(narrow, full)  # the full volume is another (deeper) computation


def test_narrowed_search_restores_the_config_on_error_and_never_widens(model):
    with pytest.raises(RuntimeError), narrowed_search(model, 64):
        raise RuntimeError("boom")
    assert model.config.max_disparity == 96
    with narrowed_search(model, 500) as cfg:
        assert cfg is model.config and cfg.max_disparity == 96


def test_matcher_searches_the_requested_range_only_when_adaptive(model):
    left, right = pair()
    full = CFPNetMatcher(model=model, adaptive_bins=False).match(left, right, None, 20)
    adaptive = CFPNetMatcher(model=model, adaptive_bins=True).match(left, right, None, 20)
    unbounded = CFPNetMatcher(model=model, adaptive_bins=True).match(left, right)
    assert full.info["network_bins"] == 96 and unbounded.info["network_bins"] == 96
    assert adaptive.info["network_bins"] == 32 and adaptive.info["max_disparity"] == 20
    with torch.inference_mode(), narrowed_search(model, 32):
        ref = CFPNetMatcher(model=model, adaptive_bins=False).match(left, right, None, 20)
    np.testing.assert_array_equal(adaptive.disparity, ref.disparity)
    assert model.config.max_disparity == 96


def test_the_weights_metadata_sets_the_default(tmp_path, model):
    plain = save_checkpoint(tmp_path / "plain", model, metadata={})
    tagged = save_checkpoint(tmp_path / "tagged", model, metadata={"search_bins": "adaptive"})
    assert CFPNetMatcher(plain).adaptive_bins is False
    assert CFPNetMatcher(tagged).adaptive_bins is True
    assert CFPNetMatcher(tagged, adaptive_bins=False).adaptive_bins is False


def test_the_disparity_config_passes_it_and_checks_it():
    from stereopipe.config import CFPNetParams
    from stereopipe.errors import ConfigError
    from stereopipe.matchers import make_matcher

    assert make_matcher("cfpnet", adaptive_bins=False).adaptive_bins is False
    assert make_matcher("cfpnet").adaptive_bins is True  # the shipped weights' metadata: the requested range
    with pytest.raises(ConfigError, match="adaptive_bins"):
        CFPNetParams.from_dict({"adaptive_bins": "yes"})


def test_memory_is_planned_for_the_bins_searched(model):
    from cfpnet.memory import estimate_memory

    left, right = pair(64, 128)
    narrow = estimate_memory(CFPNetConfig(max_disparity=32, width=0.25, blocks=(1, 2, 1)), 64, 128)
    full = estimate_memory(TRAINED, 64, 128)
    assert narrow < full
    limit = (narrow + full) // 2  # fits the shallow volume at full size, not the full one
    a = CFPNetMatcher(model=model, adaptive_bins=True, memory_limit_bytes=limit).match(left, right, None, 24)
    f = CFPNetMatcher(model=model, adaptive_bins=False, memory_limit_bytes=limit).match(left, right, None, 24)
    assert a.info["scale_factor"] == 1.0 and a.info["network_bins"] == 32
    assert f.info["scale_factor"] > 1.0 and f.info["network_bins"] == 96


def test_without_a_requested_range_the_calibrations_ndisp_bounds_the_search(model):
    import dataclasses

    from tests.test_cfpnet_matcher import geometry

    left, right = pair()
    geom = geometry(96, 40)
    stated = dataclasses.replace(geom, ndisp=20)
    m = CFPNetMatcher(model=model, adaptive_bins=True)
    assert m.match(left, right, stated).info["network_bins"] == 32
    assert m.match(left, right, geom).info["network_bins"] == 96  # no bound stated: the full range
    nonsense = dataclasses.replace(geom, ndisp=5000)  # sanitised as SGM sanitises it
    sane = disparity_range(96, nonsense, ndisp=5000)
    assert sane.num_disparities < 96
    assert m.match(left, right, nonsense).info["network_bins"] == search_bins(sane.num_disparities, 96)
    assert CFPNetMatcher(model=model, adaptive_bins=False).match(left, right, stated).info["network_bins"] == 96
