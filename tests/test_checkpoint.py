"""Checkpoints: safetensors round trip, metadata, fp16 storage, wrong-config errors, the authors' layout,
and training-state resume."""

from __future__ import annotations

import json
import math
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
from cfpnet.model.names import from_authors_key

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
    assert "mis-shaped keys: aggregation.encoder.down16.0.0.weight (checkpoint (16, 8, 3, 3, 3), model " \
        "(32, 16, 3, 3, 3))" in msg
    assert "differing fields: width (checkpoint 0.25, model 0.5)" in msg
    deeper = CFPNetConfig(max_disparity=32, width=0.25, blocks=(1, 3, 1))
    with pytest.raises(CheckpointError, match=r"missing keys: feature_extraction\.backbone\.stage2\.blocks\.2\."):
        load_checkpoint(path, config=deeper)
    spp = CFPNetConfig(max_disparity=32, width=0.25, blocks=(1, 2, 1), pyramid="spp")
    with pytest.raises(CheckpointError, match=r"unexpected keys: .*\.dilated\."):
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


def _authors_names(model: torch.nn.Module) -> dict[str, str]:
    """Our tensor name -> the authors' name of it, taken from their real key list (a model with fewer
    blocks than the paper's has a subset of those names)."""
    ours = set(model.state_dict())
    names = {from_authors_key(k): k for k, _, _ in authors_key_list()}
    names = {k: v for k, v in names.items() if k in ours}
    assert set(names) == ours, sorted(ours - set(names))[:5]
    return names


def _authors_layout(model: torch.nn.Module, config: CFPNetConfig) -> dict:
    """Our state dict as the authors' DataParallel code saves it: their names, ``module.`` prefix, no
    ``num_batches_tracked`` (as old checkpoints), plus the two unused ``deconv6_*`` modules with their
    real shapes."""
    with_unused = cfpnet.build(CFPNetConfig(**{**config.to_dict(), "keep_unused": True}))
    names = _authors_names(with_unused)
    state = {names[k]: v.clone() for k, v in model.state_dict().items() if not k.endswith("num_batches_tracked")}
    extra = {names[k]: torch.randn_like(v) if v.is_floating_point() else v
             for k, v in with_unused.state_dict().items()
             if ".unused." in k and not k.endswith("num_batches_tracked")}
    assert extra and all(k.startswith("module.deconv6_") for k in extra)
    state.update(extra)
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
    assert not any(".unused." in k for k in loaded.state_dict())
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


def test_an_empty_or_corrupt_training_state_says_so(tmp_path):
    """An empty file made torch.load raise an EOFError with no text (the message ended in a colon); random
    bytes gave torch's advice to load with weights_only=False."""
    empty = tmp_path / "step_1.train.pt"
    empty.write_bytes(b"")
    with pytest.raises(CheckpointError, match=r"step_1.train.pt is empty \(0 bytes\), not a training-state file"):
        load_training_state(empty)
    junk = tmp_path / "step_2.train.pt"
    junk.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(CheckpointError, match=r"not a readable training-state file \(corrupt") as err:
        load_training_state(junk)
    assert "weights_only" not in str(err.value)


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

    # the project's own paper network given the same tensors by name
    ours = cfpnet.cfpnet_paper().eval()
    names = _authors_names(ours)
    mine = {k: state[names[k]] for k in ours.state_dict()}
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
        assert torch.equal(got_state[from_authors_key(key)], value), key


# ------------------------------------------------------------------- the project's previous layout

DATA = Path(__file__).resolve().parent / "data"
PREVIOUS = DATA / "cfpnet-previous-layout.safetensors"  # saved by the flat module tree, before named parts


def test_mapping_functions_name_each_part() -> None:
    from cfpnet.model.names import detect_layout, from_previous_key

    expected = {
        "feature_extraction.layer0.0.1.running_var": "feature_extraction.backbone.stem.0.1.running_var",
        "feature_extraction.layer2.7.conv1.0.0.weight": "feature_extraction.backbone.stage2.blocks.7.conv1.0.0.weight",
        "feature_extraction.layer3_after.0.0.weight": "feature_extraction.backbone.stage3.shortcut.0.0.weight",
        "feature_extraction.layer1_final.0.1.bias": "feature_extraction.backbone.skip.0.1.bias",
        "feature_extraction.dilate4.2.0.weight": "feature_extraction.pyramid.levels.3.dilated.2.0.weight",
        "feature_extraction.branch1.1.0.weight": "feature_extraction.pyramid.levels.0.pooled.1.0.weight",
        "feature_extraction.concat_dilate_pool.2.weight": "feature_extraction.pyramid.fuse.2.weight",
        "feature_extraction.lastconv.0.0.weight": "feature_extraction.head.0.0.weight",
        "dres0.0.0.weight": "aggregation.encoder.stem.0.0.weight",
        "dres1.2.1.bias": "aggregation.encoder.refine.2.1.bias",
        "dres2.0.0.weight": "aggregation.encoder.down8.0.0.weight",
        "dres3.2.0.weight": "aggregation.encoder.down16.2.0.weight",
        "dres4.0.1.weight": "aggregation.encoder.down32.0.1.weight",
        "conv2_1.0.0.weight": "aggregation.path_b.lateral.0.0.weight",
        "deconv3_1.0.weight": "aggregation.path_a.up16.0.weight",
        "deconv4_2.1.bias": "aggregation.path_b.up8.1.bias",
        "deconv5_1.0.weight": "aggregation.path_a.up4.0.weight",
        "deconv6_2.0.weight": "aggregation.path_b.unused.0.weight",
        "classif1.2.bias": "aggregation.path_a.classif.2.bias",
        "dres5.0.0.weight": "aggregation.fusion.0.0.weight",
        "deconv1.0.weight": "aggregation.upsample.to_half.0.weight",
        "deconv2.1.weight": "aggregation.upsample.to_full.1.weight",
        "classify.weight": "aggregation.upsample.classify.weight",
    }
    for old, new in expected.items():
        assert from_previous_key(old) == new, old
        assert from_authors_key("module." + old.replace(".dilate4.", ".dilat4.")) == new, old
    assert from_previous_key(new) == new  # a current name is left alone
    assert detect_layout(expected) == "previous"
    assert detect_layout(expected.values()) == "current"
    assert detect_layout(["module.dres0.0.0.weight"]) == detect_layout(["feature_extraction.dilat1.0.0.weight"]) \
        == "authors"


def test_previous_layout_names_map_onto_every_configuration() -> None:
    # names and shapes of state dicts saved by the previous module tree for three configurations
    from cfpnet.model.names import from_previous_key

    saved = json.loads((DATA / "cfpnet-previous-layout-keys.json").read_text())
    for name, entry in saved.items():
        model = cfpnet.build(entry["config"])
        ours = {k: list(v.shape) for k, v in model.state_dict().items()}
        mapped = {from_previous_key(k): shape for k, shape in entry["tensors"].items()}
        assert len(mapped) == len(entry["tensors"]) and mapped == ours, name


def test_previous_layout_checkpoint_loads_and_gives_the_same_output(tmp_path) -> None:
    from safetensors.torch import load_file

    from cfpnet.checkpoint import read_tensor_specs

    assert "dres0.0.0.weight" in read_tensor_specs(PREVIOUS)  # really the old layout
    ref = load_file(str(DATA / "cfpnet-previous-layout-output.safetensors"))  # outputs of the old code
    for model in (load_checkpoint(PREVIOUS)[0], cfpnet.load(str(PREVIOUS))):
        with torch.inference_mode():
            model.fast = False  # the plain modules: the same operations as the old code ran
            disp, conf = model(ref["left"], ref["right"], return_confidence=True)
            model.fast = True
            fast = model(ref["left"], ref["right"])
        assert ref["disparity"].std() > 0.3
        assert torch.allclose(disp, ref["disparity"], atol=1e-5) and torch.allclose(conf, ref["confidence"], atol=1e-6)
        assert (fast - ref["disparity"]).abs().max() < 1e-3
    # saving writes the current layout, which loads to the same network
    resaved = save_checkpoint(tmp_path / "again", model, metadata={"note": "re-saved"})
    assert not any(k.startswith(("dres", "feature_extraction.layer")) for k in read_tensor_specs(resaved))
    again, _, _ = load_checkpoint(resaved)
    sd, sd2 = model.state_dict(), again.state_dict()
    assert sd.keys() == sd2.keys() and all(torch.equal(sd[k], sd2[k]) for k in sd)


def test_previous_layout_training_state_restores() -> None:
    from safetensors.torch import load_file

    from cfpnet.checkpoint import load_state_into, read_checkpoint_header

    cfg, _ = read_checkpoint_header(PREVIOUS)
    old = load_file(str(PREVIOUS))  # what the trainer's resume reads: the raw old-layout tensors
    model = cfpnet.build(cfg)
    load_state_into(model, old, source="resume")
    assert torch.equal(model.state_dict()["aggregation.encoder.stem.0.0.weight"], old["dres0.0.0.weight"].float())


# ------------------------------------------------------------------------ hostile checkpoint headers


def _header_only_checkpoint(path: Path, config: object, tensors: dict | None = None, metadata: str = "{}") -> Path:
    """A hand-made safetensors file: the cfpnet header with ``config`` (a JSON value, or a raw string)
    and tiny tensors (default: one float32 scalar per name of ``tensors``; no big data)."""
    from safetensors.torch import save_file

    from cfpnet.checkpoint import CHECKPOINT_FORMAT

    cfg_text = config if isinstance(config, str) else json.dumps(config)
    save_file(tensors or {"x": torch.zeros(1)}, str(path),
              metadata={"format": CHECKPOINT_FORMAT, "config": cfg_text, "metadata": metadata})
    return path


HOSTILE_CONFIGS = {
    "huge width": ({**TINY.to_dict(), "width": 1e6}, "CFPNetConfig.width"),
    "huge blocks": ({**TINY.to_dict(), "blocks": [3, 10**8, 3]}, "CFPNetConfig.blocks"),
    "string width": ({"width": "0.5"}, "CFPNetConfig.width"),
    "negative disparity": ({"max_disparity": -192}, "CFPNetConfig.max_disparity"),
    "float disparity": ({"max_disparity": 1e12}, "CFPNetConfig.max_disparity"),
    "nested junk": ({"dilations": [[[[{"a": [1]}]]]] * 4}, "CFPNetConfig.dilations"),
    "junk pools": ({"pool_sizes": {"a": 1}}, "CFPNetConfig.pool_sizes"),
    "many levels": ({"pool_sizes": [2] * 10**5, "dilations": [[1, 1]] * 10**5}, "CFPNetConfig.pool_sizes"),
    "null pyramid": ({"pyramid": None}, "CFPNetConfig.pyramid"),
    "unknown field": ({"maxdisp": 192}, "unknown field"),
    "not an object": ([1, 2, 3], "expected a JSON object"),
    "deeply nested": ("[" * 100_000 + "]" * 100_000, "not valid JSON"),
    "not JSON": ("{width: 1", "not valid JSON"),
    # every field in range, but 8x wide with 128 blocks per stage: 3.4 G parameters, 13.5 GB
    "over the size limit": ({"width": 8.0, "blocks": [128, 128, 128]}, "above the limit of 500 M"),
}


def _no_network_is_built(monkeypatch) -> list:
    """Record every CFPNet construction's device ('meta' builds allocate nothing)."""
    from cfpnet.model.network import CFPNet

    built: list = []
    init = CFPNet.__init__

    def recording(self, *args, **kwargs):
        init(self, *args, **kwargs)
        built.append(next(self.parameters()).device.type)

    monkeypatch.setattr(CFPNet, "__init__", recording)
    return built


@pytest.mark.parametrize("case", list(HOSTILE_CONFIGS))
def test_hostile_header_config_is_refused_before_anything_is_built(tmp_path, monkeypatch, case: str) -> None:
    config, message = HOSTILE_CONFIGS[case]
    path = _header_only_checkpoint(tmp_path / "bomb.safetensors", config)
    assert path.stat().st_size < 20_000 or case in ("deeply nested", "many levels")
    built = _no_network_is_built(monkeypatch)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path)
    assert message in str(err.value) and str(path) in str(err.value)
    assert built == []
    with pytest.raises(CheckpointError):
        cfpnet.load(str(path))


def test_bad_metadata_is_refused(tmp_path) -> None:
    for meta in ("[1]", "{", "[" * 50_000 + "]" * 50_000):
        path = _header_only_checkpoint(tmp_path / "m.safetensors", TINY.to_dict(), metadata=meta)
        with pytest.raises(CheckpointError, match="header field 'metadata'"):
            load_checkpoint(path)
        with pytest.raises(CheckpointError, match="header field 'metadata'"):
            read_checkpoint_metadata(path)


def test_tensor_shapes_are_checked_before_the_network_is_allocated(tmp_path, monkeypatch) -> None:
    # the tensors of a small network under a header that declares a 16x wider one (in range, ~70 M params)
    small = tiny_model()
    state = {k: v.contiguous() for k, v in small.state_dict().items()}
    wide = {**TINY.to_dict(), "width": 4.0}
    path = _header_only_checkpoint(tmp_path / "wide.safetensors", wide, tensors=state)
    built = _no_network_is_built(monkeypatch)
    with pytest.raises(CheckpointError, match=r"(?s)wide\.safetensors does not fit.*mis-shaped keys"):
        load_checkpoint(path)
    assert built == ["meta"]  # only the shapes were built, on the meta device
    # right shapes, a tensor of the wrong kind (an integer weight) or a name too many
    bad = dict(state)
    bad["aggregation.fusion.0.0.weight"] = bad["aggregation.fusion.0.0.weight"].to(torch.int32)
    path = _header_only_checkpoint(tmp_path / "int.safetensors", TINY.to_dict(), tensors=bad)
    with pytest.raises(CheckpointError, match="dtype of the wrong kind.*aggregation.fusion.0.0.weight"):
        load_checkpoint(path)
    extra = {**state, "feature_extraction.surprise": torch.zeros(2)}
    path = _header_only_checkpoint(tmp_path / "extra.safetensors", TINY.to_dict(), tensors=extra)
    with pytest.raises(CheckpointError, match="unexpected keys: feature_extraction.surprise"):
        load_checkpoint(path)


_RSS_CHILD = r"""
import json, resource, sys
import torch, cfpnet
from cfpnet.checkpoint import load_checkpoint
from cfpnet.errors import CheckpointError

before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
for path in sys.argv[1:]:
    try:
        load_checkpoint(path)
    except CheckpointError:
        pass
print(json.dumps({"grew_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before}))
"""


def test_hostile_headers_allocate_little(tmp_path) -> None:
    import subprocess
    import sys

    paths = [str(_header_only_checkpoint(tmp_path / f"{i}.safetensors", HOSTILE_CONFIGS[c][0]))
             for i, c in enumerate(["huge width", "huge blocks", "over the size limit", "many levels"])]
    state = {k: v.contiguous() for k, v in tiny_model().state_dict().items()}
    paths.append(str(_header_only_checkpoint(tmp_path / "wide.safetensors", {**TINY.to_dict(), "width": 4.0},
                                             tensors=state)))
    res = subprocess.run([sys.executable, "-c", _RSS_CHILD, *paths], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    grew = json.loads(res.stdout.strip().splitlines()[-1])["grew_kib"]
    assert grew < 64 * 1024, f"peak RSS grew by {grew / 1024:.0f} MiB"
