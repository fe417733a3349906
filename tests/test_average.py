"""Checkpoint averaging (cfpnet.average): the mean of every floating tensor, the last input's metadata
with its sources, refusal of mixed configs, and the command line."""

from __future__ import annotations

import pytest
import torch

from cfpnet.average import average_checkpoints, main
from cfpnet.checkpoint import load_checkpoint, read_checkpoint_metadata, save_checkpoint
from cfpnet.config import CFPNetConfig
from cfpnet.errors import CheckpointError
from tests.test_checkpoint import TINY, tiny_model


def _two(tmp_path):
    a = save_checkpoint(tmp_path / "a", tiny_model(seed=1), metadata={"iterations": 100, "note": "first"})
    b = save_checkpoint(tmp_path / "b", tiny_model(seed=2), metadata={"iterations": 300, "note": "second",
                                                                      "validation": {"x": 1}})
    return a, b


def test_average_is_the_mean_of_each_tensor(tmp_path):
    a, b = _two(tmp_path)
    out = average_checkpoints([a, b], tmp_path / "avg.safetensors")
    ma, mb, mo = (load_checkpoint(p)[0].state_dict() for p in (a, b, out))
    floats = [k for k, v in ma.items() if v.is_floating_point()]
    assert any("running_var" in k for k in floats)  # batch-norm statistics are averaged too
    assert sum(not torch.equal(ma[k], mb[k]) for k in floats) > len(floats) // 2  # two different networks
    for k in floats:
        torch.testing.assert_close(mo[k], (ma[k].double() + mb[k].double()).div(2).float(), rtol=0, atol=1e-7)
    for k, v in ma.items():
        if not v.is_floating_point():
            assert torch.equal(mo[k], mb[k])
    meta = read_checkpoint_metadata(out)
    assert meta["iterations"] == 300 and meta["note"] == "second"
    assert "validation" not in meta  # a record describes one file, not the mean
    assert [s["iterations"] for s in meta["averaged_from"]] == [100, 300]


def test_average_of_identical_checkpoints_is_unchanged(tmp_path):
    a = save_checkpoint(tmp_path / "a", tiny_model(seed=3))
    out = average_checkpoints([a, a], tmp_path / "same")
    x = torch.rand(1, 3, 32, 48)
    with torch.no_grad():
        ref, avg = (load_checkpoint(p)[0](x, x.roll(2, dims=3)) for p in (a, out))
    torch.testing.assert_close(avg, ref, rtol=1e-5, atol=1e-5)


def test_average_refuses_other_networks_and_single_inputs(tmp_path):
    a = save_checkpoint(tmp_path / "a", tiny_model())
    wider = CFPNetConfig(**{**TINY.to_dict(), "width": 0.5})
    b = save_checkpoint(tmp_path / "b", tiny_model(wider))
    with pytest.raises(CheckpointError, match="config differs"):
        average_checkpoints([a, b], tmp_path / "avg")
    with pytest.raises(CheckpointError, match="at least two"):
        average_checkpoints([a], tmp_path / "avg")
    assert not (tmp_path / "avg.safetensors").exists()


def test_average_command_line(tmp_path, capsys):
    a, b = _two(tmp_path)
    main([str(tmp_path / "cli.safetensors"), str(a), str(b)])
    assert "mean of 2 checkpoints" in capsys.readouterr().out
    assert read_checkpoint_metadata(tmp_path / "cli.safetensors")["averaged_from"][0]["path"] == str(a)
    with pytest.raises(SystemExit, match="cfpnet.average: .*not found"):
        main([str(tmp_path / "x.safetensors"), str(a), str(tmp_path / "missing.safetensors")])
