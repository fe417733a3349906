"""Checkpoints: safetensors round trip, metadata, fp16 storage, wrong-config errors, the authors' layout,
and training-state resume."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest
import torch

import cfpnet
from cfpnet.checkpoint import (
    checkpoint_paths,
    load_authors_checkpoint,
    load_checkpoint,
    load_training_state,
    read_checkpoint_metadata,
    save_checkpoint,
    save_training_state,
    validation_record,
)
from cfpnet.config import CFPNetConfig
from cfpnet.errors import CheckpointError

TINY = CFPNetConfig(max_disparity=32, width=0.25, blocks=(1, 2, 1))


def tiny_model(config: CFPNetConfig = TINY, seed: int = 0) -> torch.nn.Module:
    """A small CFP-Net with random weights and non-trivial BatchNorm statistics, in eval mode."""
    torch.manual_seed(seed)
    model = cfpnet.build(config)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, (torch.nn.BatchNorm2d, torch.nn.BatchNorm3d)):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 1.5)
                m.weight.uniform_(0.5, 1.5)
                m.num_batches_tracked.fill_(7)
    return model.eval()


def pair(h: int = 40, w: int = 72, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    left = torch.randn(1, 3, h, w, generator=g)
    return left, torch.roll(left, shifts=-3, dims=-1)


META = {
    "training_data": ["synthetic", "middlebury2005/Art"],
    "iterations": 1234,
    "metrics": {"train_epe": 1.5},
    "validation": validation_record(["teddy", "cones"], "bad2_all", {"teddy": 0.2, "cones": 0.3},
                                    {"teddy": 0.25, "cones": 0.35}, command="stereopipe eval ..."),
}


def test_round_trip_identical_outputs_and_metadata(tmp_path):
    model = tiny_model()
    left, right = pair()
    with torch.no_grad():
        expected = model(left, right)
    path = save_checkpoint(tmp_path / "net", model, metadata=META)
    assert path.name == "net.safetensors" and path.is_file()
    loaded, config, meta = load_checkpoint(path)
    assert config == TINY
    assert not loaded.training
    with torch.no_grad():
        assert torch.equal(loaded(left, right), expected)
    for key in ("training_data", "iterations", "metrics", "validation"):
        assert meta[key] == META[key]
    assert meta["normalisation"]["mean"] == [0.485, 0.456, 0.406]
    assert meta["versions"]["torch"] == torch.__version__
    assert meta["parameters"] == cfpnet.count_parameters(model)
    assert meta["storage_dtype"] == "float32"
    # BatchNorm counters survive too (a bit-exact state, not just the parameters)
    sd, sd2 = model.state_dict(), loaded.state_dict()
    assert all(torch.equal(sd[k], sd2[k]) for k in sd)
    # human-readable sidecar with the same content; header readable without the tensors
    side = json.loads(checkpoint_paths(path)[1].read_text())
    assert side["config"] == TINY.to_dict() and side["metadata"]["iterations"] == 1234
    assert read_checkpoint_metadata(path)["validation"]["cfpnet_mean"] == pytest.approx(0.25)


def test_fp16_storage_is_half_the_size_and_close(tmp_path):
    model = tiny_model()
    left, right = pair()
    p32 = save_checkpoint(tmp_path / "a", model)
    p16 = save_checkpoint(tmp_path / "b", model, dtype=torch.float16, sidecar=False)
    assert not checkpoint_paths(p16)[1].exists()
    assert p16.stat().st_size < 0.6 * p32.stat().st_size
    loaded, _, meta = load_checkpoint(p16)
    assert meta["storage_dtype"] == "float16"
    assert all(p.dtype == torch.float32 for p in loaded.parameters())
    with torch.no_grad():
        diff = (loaded(left, right) - model(left, right)).abs().max().item()
    assert diff < 0.05  # px; weights rounded to 11 significant bits


def test_wrong_configuration_fails_with_keys_and_both_configs(tmp_path):
    path = save_checkpoint(tmp_path / "net", tiny_model())
    wider = CFPNetConfig(max_disparity=32, width=0.5, blocks=(1, 2, 1))
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path, config=wider)
    msg = str(err.value)
    assert "mis-shaped keys: classif1.0.0.weight (checkpoint (16, 32, 3, 3, 3), model (32, 64, 3, 3, 3))" \
        in msg
    assert "differing fields: width (checkpoint 0.25, model 0.5)" in msg
    deeper = CFPNetConfig(max_disparity=32, width=0.25, blocks=(1, 3, 1))
    with pytest.raises(CheckpointError, match=r"missing keys: feature_extraction\.layer2\.2\."):
        load_checkpoint(path, config=deeper)
    spp = CFPNetConfig(max_disparity=32, width=0.25, blocks=(1, 2, 1), pyramid="spp")
    with pytest.raises(CheckpointError, match="unexpected keys: .*dilate"):
        load_checkpoint(path, config=spp)


def test_unreadable_files_raise_checkpoint_error(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "absent.safetensors")
    bad = tmp_path / "junk.safetensors"
    bad.write_bytes(b"not a safetensors file at all")
    with pytest.raises(CheckpointError, match="not a readable safetensors"):
        load_checkpoint(bad)
    from safetensors.torch import save_file

    save_file({"x": torch.zeros(2)}, str(tmp_path / "foreign.safetensors"))
    with pytest.raises(CheckpointError, match="'format'"):
        load_checkpoint(tmp_path / "foreign.safetensors")


def _authors_name(key: str) -> str:
    """The authors' name of one of our tensors (their dilated branches are ``dilat1..4``)."""
    return re.sub(r"^feature_extraction\.dilate(\d)\.", r"feature_extraction.dilat\1.", key)


def _authors_layout(model: torch.nn.Module, config: CFPNetConfig) -> dict:
    """Our state dict as the authors' DataParallel code saves it: their names, ``module.`` prefix, no
    ``num_batches_tracked`` (as old checkpoints), plus the two unused ``deconv6_*`` modules with their
    real shapes."""
    with_unused = cfpnet.build(CFPNetConfig(**{**config.to_dict(), "keep_unused": True}))
    state = {f"module.{_authors_name(k)}": v.clone() for k, v in model.state_dict().items()
             if not k.endswith("num_batches_tracked")}
    extra = {k: torch.randn_like(v) if v.is_floating_point() else v
             for k, v in with_unused.state_dict().items()
             if k.startswith("deconv6_") and not k.endswith("num_batches_tracked")}
    assert extra, "the keep_unused model should have deconv6_* tensors"
    state.update({f"module.{k}": v for k, v in extra.items()})
    return {"epoch": 910, "state_dict": state, "train_loss": torch.tensor(0.42)}


def test_authors_layout_loads_and_gives_identical_output(tmp_path):
    config = TINY
    model = tiny_model(config)
    left, right = pair()
    with torch.no_grad():
        expected = model(left, right)
    blob = _authors_layout(model, config)
    path = tmp_path / "checkpoint_910.tar"
    torch.save(blob, path)
    loaded, cfg, meta = load_authors_checkpoint(path, config)
    assert cfg == config and meta["epoch"] == 910 and meta["train_loss"] == pytest.approx(0.42)
    assert not any(k.startswith("deconv6") for k in loaded.state_dict())
    with torch.no_grad():
        assert torch.equal(loaded(left, right), expected)
    # and into a configuration that keeps the unused modules, strict loading still works
    keep = CFPNetConfig(**{**config.to_dict(), "keep_unused": True})
    loaded_keep, _, _ = load_authors_checkpoint(blob, keep)
    with torch.no_grad():
        assert torch.equal(loaded_keep(left, right), expected)


def test_authors_layout_into_wrong_config_fails_clearly(tmp_path):
    blob = _authors_layout(tiny_model(), TINY)
    expected = "(?s)authors' checkpoint does not fit.*mis-shaped.*store no configuration"
    with pytest.raises(CheckpointError, match=expected):
        load_authors_checkpoint(blob, CFPNetConfig(max_disparity=32, width=0.5, blocks=(1, 2, 1)))
    not_torch = tmp_path / "x.tar"
    not_torch.write_text("hello")
    with pytest.raises(CheckpointError, match="weights_only"):
        load_authors_checkpoint(not_torch, TINY)


def _train_steps(model, opt, sched, n: int) -> list[float]:
    losses = []
    model.train()
    for _ in range(n):
        left = torch.randn(1, 3, 32, 64)
        right = torch.roll(left, -2, dims=-1)
        loss = cfpnet.disparity_loss(model(left, right), torch.full((1, 32, 64), 2.0), max_disparity=32)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(loss.item())
    return losses


def test_training_state_resume_is_bit_exact(tmp_path):
    small = CFPNetConfig(max_disparity=32, width=0.125, blocks=(1, 1, 1), upsampling="trilinear")

    def fresh():
        torch.manual_seed(3)
        m = cfpnet.build(small)
        o = torch.optim.Adam(m.parameters(), lr=1e-3)
        return m, o, torch.optim.lr_scheduler.StepLR(o, step_size=1, gamma=0.9)

    model, opt, sched = fresh()
    _train_steps(model, opt, sched, 1)
    path = save_training_state(tmp_path / "run.train.pt", model=model, optimizer=opt, scheduler=sched,
                               step=1, extra={"best_epe": 3.5})
    continued = _train_steps(model, opt, sched, 1)

    model2, opt2, sched2 = fresh()
    torch.manual_seed(999)  # different RNG state: the file must restore it
    payload = load_training_state(path, model=model2, optimizer=opt2, scheduler=sched2)
    assert payload["step"] == 1 and payload["extra"] == {"best_epe": 3.5}
    assert _train_steps(model2, opt2, sched2, 1) == continued
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), model2.state_dict().values(),
                                                  strict=True))


def test_authors_layout_of_the_paper_network_maps_every_tensor():
    paper = cfpnet.build(CFPNetConfig())
    blob = _authors_layout(paper, CFPNetConfig())
    unused = sum(v.numel() for k, v in blob["state_dict"].items() if k.startswith("module.deconv6_")
                 and not k.endswith(("running_mean", "running_var")))
    assert unused == 155_776  # CFPNET.md: the two unused transposed convolutions (+ their BN affine)
    loaded, _, _ = load_authors_checkpoint(blob)  # default config = the paper's network
    ref, got = paper.state_dict(), loaded.state_dict()
    assert set(ref) == set(got) and all(torch.equal(ref[k], got[k]) for k in ref)


def test_wrapped_models_are_saved_without_prefixes(tmp_path):
    model = tiny_model()
    path = save_checkpoint(tmp_path / "dp", torch.nn.DataParallel(model))
    loaded, _, _ = load_checkpoint(path)
    assert set(loaded.state_dict()) == set(model.state_dict())


# ------------------------------------------------------------------- the authors' real key list

AUTHORS_KEYS = Path(__file__).resolve().parent / "data" / "cfpnet-authors-keys.txt"
_DTYPES = {"float32": torch.float32, "int64": torch.int64}


def authors_key_list() -> list[tuple[str, tuple[int, ...], torch.dtype]]:
    """(key, shape, dtype) of every tensor of a checkpoint saved by the authors' training script
    (``tests/data/cfpnet-authors-keys.txt``, derived from their code: paper network, maxdisp 192)."""
    rows = []
    for line in AUTHORS_KEYS.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        key, shape, dtype = line.split("\t")
        dims = tuple(int(v) for v in shape.strip("()").split(",") if v.strip())
        rows.append((key, dims, _DTYPES[dtype]))
    return rows


def random_authors_state(seed: int = 0) -> dict[str, torch.Tensor]:
    """Random tensors of the listed shapes and dtypes: conv weights with He scaling, BN statistics
    in sane ranges (positive variances), integer counters."""
    g = torch.Generator().manual_seed(seed)
    state = {}
    for key, shape, dtype in authors_key_list():
        if dtype == torch.int64:
            state[key] = torch.randint(0, 1000, shape, generator=g, dtype=dtype)
        elif key.endswith("running_var") or (key.endswith("weight") and len(shape) == 1):
            state[key] = torch.rand(shape, generator=g) + 0.5
        elif len(shape) == 1:  # BN bias / running mean, classif bias
            state[key] = (torch.rand(shape, generator=g) - 0.5) * 0.2
        else:
            fan_in = shape[1] * math.prod(shape[2:]) if not key.startswith("module.deconv") else \
                shape[0] * math.prod(shape[2:])
            state[key] = torch.randn(shape, generator=g) * math.sqrt(2.0 / fan_in)
    return state


def test_authors_key_list_is_the_paper_network_plus_unused_modules():
    rows = authors_key_list()
    n_params = sum(math.prod(s) for k, s, _ in rows if not k.endswith(("running_mean", "running_var",
                                                                         "num_batches_tracked")))
    assert len(rows) == 450 and n_params == 4_688_514
    unused = sum(math.prod(s) for k, s, _ in rows if k.startswith("module.deconv6_")
                 and not k.endswith(("running_mean", "running_var", "num_batches_tracked")))
    # the authors build deconv6_1/deconv6_2 (ConvTranspose3d 32->32, k 3 and 5, + BN) but never call them
    assert unused == 155_776 and n_params - unused == cfpnet.count_parameters(cfpnet.cfpnet_paper()) == 4_532_738


@pytest.mark.usefixtures("one_thread")
def test_a_real_authors_checkpoint_loads_through_cfpnet_load(tmp_path):
    state = random_authors_state()
    path = tmp_path / "checkpoint_10.tar"
    torch.save({"epoch": 10, "state_dict": state, "train_loss": 0.8}, path)  # as the authors' script does
    loaded = cfpnet.load(str(path))
    assert loaded.config == CFPNetConfig() and loaded.metadata["epoch"] == 10
    assert cfpnet.count_parameters(loaded) == 4_532_738

    # the project's own paper network given the same tensors by name (their dilat<i> is our dilate<i>)
    ours = cfpnet.cfpnet_paper().eval()
    mine = {k: state[f"module.{_authors_name(k)}"] for k in ours.state_dict()}
    ours.load_state_dict(mine, strict=True)
    g = torch.Generator().manual_seed(5)
    left = torch.randn(1, 3, 64, 128, generator=g)
    right = torch.roll(left, -6, dims=-1)
    with torch.inference_mode():
        expected = ours(left, right)
        got = loaded(left, right)
    assert expected.std() > 0.1  # a non-trivial output
    assert torch.equal(got, expected)
    # every listed tensor is in use (deconv6_* only in the keep_unused configuration, which loads all 450)
    full, _, _ = load_authors_checkpoint(path, CFPNetConfig(keep_unused=True))
    assert cfpnet.count_parameters(full) == 4_688_514
    got_state = full.state_dict()
    assert len(got_state) == 450
    for key, value in state.items():
        assert torch.equal(got_state[_project_name(key)], value), key


def _project_name(authors_key: str) -> str:
    return re.sub(r"^feature_extraction\.dilat(\d)\.", r"feature_extraction.dilate\1.",
                  authors_key.removeprefix("module."))
