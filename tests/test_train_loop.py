"""The training loop: config checks, schedules, the data mix, bit-exact resume, a short run that learns.

All runs use the real CFP-Net at a tiny width on 64x96 crops. The data source here is a small
plane-warp generator with exact ground truth (left = right texture warped by a planar disparity),
unless the project's synthetic generator is available.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from cfpnet.train.config import TrainConfigError, config_from_dict, load_config
from cfpnet.train.loop import Trainer, Validator, run_training
from cfpnet.train.mix import MixedStream, StepBatchSampler, collate, default_augment, to_training_tensors
from cfpnet.train.schedule import build_optimizer, build_scheduler

pytestmark = pytest.mark.usefixtures("one_thread")


TINY_MODEL = {"width": 0.125, "max_disparity": 32, "blocks": [1, 1, 1], "upsampling": "deconv"}


class PlaneSource:
    """Textured pairs with an exact planar disparity ``d = a + b x + c y`` (pixels, left view).

    The right view is a smoothed-noise texture; the left view samples it at ``x - d`` (bilinear),
    so the left disparity is exact and there are no occlusions.
    """

    def __init__(
        self, size: tuple[int, int] = (64, 96), max_disp: float = 20.0, name: str = "planes"
    ) -> None:
        self.size, self.max_disp, self.name = size, max_disp, name

    def generate(self, seed: int) -> dict:
        rng = np.random.default_rng(seed)
        h, w = self.size
        g = torch.Generator().manual_seed(int(rng.integers(2**62)))
        noise = torch.rand(1, 3, h // 4 + 2, w // 4 + 2, generator=g)
        tex = F.interpolate(noise, size=(h, w), mode="bicubic", align_corners=False)
        tex = (tex + 0.15 * torch.rand(1, 3, h, w, generator=g)).clamp(0, 1)
        ys, xs = torch.meshgrid(
            torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij"
        )
        a = float(rng.uniform(2, self.max_disp * 0.6))
        b, c = float(rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.05, 0.05))
        disp = (a + b * xs + c * ys).clamp(0, self.max_disp)
        grid = torch.stack([2 * (xs - disp) / (w - 1) - 1, 2 * ys / (h - 1) - 1], dim=-1)[None]
        left = F.grid_sample(tex, grid, mode="bilinear", padding_mode="border", align_corners=True)[0]
        disp = torch.where(xs - disp >= 0, disp, torch.full_like(disp, float("nan")))
        return {"left": left, "right": tex[0], "disparity": disp, "valid": torch.isfinite(disp)}

    def draw(self, rng: np.random.Generator) -> dict:
        return self.generate(int(rng.integers(2**62)))


def small_config(tmp_path: Path, **train: object) -> dict:
    return {
        "seed": 3,
        "out_dir": str(tmp_path / "run"),
        "model": dict(TINY_MODEL),
        "data": {
            "crop": [64, 96],
            "batch_size": 1,
            "augment": None,
            "sources": [{"type": "synthetic", "weight": 1.0}],
        },
        "validation": {"every": 0, "synthetic": None},
        "optimizer": {"name": "adamw", "lr": 2e-3},
        "schedule": {"name": "cosine", "warmup_steps": 1, "min_lr": 1e-4},
        "train": {
            "max_steps": 6,
            "amp": "bf16",
            "device": "cpu",
            "checkpoint_every": 3,
            "log_every": 1,
            "progress": False,
            "tensorboard": False,
            **train,
        },
    }


def plane_validator(count: int = 3, max_disparity: int = 32) -> Validator:
    src = PlaneSource()
    return Validator(
        [(f"plane/{i}", to_training_tensors(src.generate(10_000 + i))) for i in range(count)], max_disparity
    )


# --------------------------------------------------------------------------------------- config


def test_config_file_errors_name_file_and_field(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("optimizer: {name: sgd}\n")
    with pytest.raises(TrainConfigError, match=r"bad\.yaml.*optimizer\.name.*adam, adamw.*'sgd'"):
        load_config(p)
    p.write_text("data: {crop: [64]}\n")
    with pytest.raises(TrainConfigError, match=r"data\.crop.*two integers"):
        load_config(p)
    p.write_text("train: {max_step: 5}\n")
    with pytest.raises(TrainConfigError, match=r"train\.max_step.*unknown key"):
        load_config(p)
    p.write_text("data: {sources: [{type: dataset, weight: 1}]}\n")
    with pytest.raises(TrainConfigError, match=r"data\.sources\[0\]\.path"):
        load_config(p)
    p.write_text("data: {sources: [{type: synthetic, mirrored: true}]}\n")
    with pytest.raises(TrainConfigError, match=r"data\.sources\[0\]\.mirrored.*'dataset'"):
        load_config(p)
    with pytest.raises(TrainConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")
    p.write_text("optimizer: {lr: 1e-3}\nschedule: {name: step, step_size: 10}\n")  # YAML 1.1 '1e-3' string
    cfg = load_config(p)
    assert cfg.optimizer.lr == 1e-3 and cfg.schedule.name == "step"
    assert config_from_dict(cfg.to_dict()).to_dict() == cfg.to_dict()


def test_validation_datasets_take_plain_paths_as_documented(tmp_path: Path) -> None:
    """``validation.datasets: [path]`` (the documented form) was refused; an untyped {path, family} was
    taken as a synthetic source."""
    mb = tmp_path / "mb"
    mb.mkdir()
    p = tmp_path / "v.yaml"
    p.write_text(f"validation: {{datasets: ['{mb}', {{path: '{mb}', family: middlebury2005_2006}}]}}\n")
    cfg = load_config(p)
    assert [(d.type, d.path, d.family) for d in cfg.validation.datasets] == [
        ("dataset", str(mb), None), ("dataset", str(mb), "middlebury2005_2006")]
    assert config_from_dict(cfg.to_dict()).to_dict() == cfg.to_dict()
    p.write_text("validation: {datasets: [5]}\n")
    with pytest.raises(TrainConfigError, match=r"validation\.datasets\[0\].*expected a mapping"):
        load_config(p)


def test_schedules_follow_their_formulas() -> None:
    def lrs(sched: dict, steps: int = 10) -> list[float]:
        cfg = config_from_dict({"optimizer": {"lr": 1.0}, "schedule": sched, "train": {"max_steps": steps}})
        opt = build_optimizer([torch.nn.Parameter(torch.zeros(1))], cfg.optimizer)
        sch = build_scheduler(opt, cfg.schedule, 1.0, steps)
        out = []
        for _ in range(steps):
            out.append(opt.param_groups[0]["lr"])
            opt.step()
            sch.step()
        return out

    assert lrs({"name": "constant"}) == [1.0] * 10
    assert lrs({"name": "step", "step_size": 4, "gamma": 0.1}) == pytest.approx(
        [1] * 4 + [0.1] * 4 + [0.01] * 2
    )
    cos = lrs({"name": "cosine", "warmup_steps": 2, "min_lr": 0.1})
    assert cos[:2] == pytest.approx([1 / 3, 2 / 3])
    assert cos[2] == pytest.approx(1.0)
    assert cos[6] == pytest.approx(0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 4 / 8)))
    assert all(a >= b for a, b in zip(cos[2:], cos[3:], strict=False))
    one = lrs({"name": "onecycle", "pct_start": 0.3})
    assert one[0] == pytest.approx(1 / 25) and max(one) == pytest.approx(1.0, rel=1e-6) and one[-1] < 1e-3


# ------------------------------------------------------------------------------------------ data


def test_stream_is_deterministic_weighted_and_rank_disjoint() -> None:
    a, b = PlaneSource(name="a"), PlaneSource(name="b")
    stream = MixedStream([a, b], [3.0, 1.0], crop=(32, 64), seed=5, augment=default_augment({}))
    s1, s2 = stream[17], stream[17]
    assert torch.equal(s1["left"], s2["left"]) and torch.equal(
        s1["disparity"],
        s2["disparity"],
    )
    assert s1["left"].shape == (3, 32, 64) and s1["disparity"].shape == (32, 64)
    assert not torch.equal(stream[18]["left"], s1["left"])
    share = np.mean([stream.source_of(i) == 0 for i in range(4000)])
    assert abs(share - 0.75) < 0.03
    r0 = StepBatchSampler(2, start_step=0, accumulate=2, rank=0, world_size=2, end_step=3)
    r1 = StepBatchSampler(2, start_step=0, accumulate=2, rank=1, world_size=2, end_step=3)
    i0 = {i for batch in r0 for i in batch}
    i1 = {i for batch in r1 for i in batch}
    assert not i0 & i1 and len(i0) == len(i1) == 12 and i0 | i1 == set(range(24))
    resumed = list(StepBatchSampler(2, start_step=1, accumulate=2, rank=1, world_size=2, end_step=3))
    assert resumed == list(r1)[2:]
    # loader workers (forked, own global RNG states) deliver exactly the same samples
    loader = torch.utils.data.DataLoader(stream, batch_sampler=r1, num_workers=2, collate_fn=collate)
    for indices, batch in zip(r1, loader, strict=True):
        direct = collate([stream[i] for i in indices])
        assert torch.equal(batch["left"], direct["left"]) and torch.equal(batch["source"], direct["source"])


# ----------------------------------------------------------------------------------------- resume


def _weights(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


@pytest.mark.parametrize("edit, match", [
    ({"optimizer": {"lr": float("inf")}}, r"optimizer\.lr.*finite positive"),
    ({"optimizer": {"lr": float("nan")}}, r"optimizer\.lr.*finite positive"),
    ({"optimizer": {"grad_clip": float("inf")}}, r"optimizer\.grad_clip"),
    ({"schedule": {"min_lr": float("nan")}}, r"schedule\.min_lr"),
    ({"schedule": {"name": "onecycle", "div_factor": 0}}, r"schedule\.div_factor"),
    ({"train": {"time_budget_s": float("nan")}}, r"train\.time_budget_s"),
    ({"train": {"threads": 100000}}, r"train\.threads.*at most 1024"),
    ({"seed": -1}, r"seed.*0\.\.2\*\*63-1"),
    ({"data": {"crop": [100000, 100000]}}, r"data\.crop\[0\].*at most 8192"),
    ({"data": {"augment": {"color_jitter": 5}}}, r"data\.augment\.color_jitter.*mapping"),
    ({"data": {"sources": [{"type": "synthetic", "size": [-5, 10]}]}}, r"data\.sources\[0\]\.size\[0\]"),
    ({"validation": {"synthetic": {"size": [0, 64]}}}, r"validation\.synthetic\.size\[0\]"),
    ({"validation": {"max_disparity": -3}}, r"validation\.max_disparity"),
])
def test_values_that_only_failed_deep_inside_torch_or_numpy_are_config_errors(tmp_path: Path, edit, match) -> None:
    """Infinite or NaN learning rates trained to NaN weights with exit 0; the others ended in tracebacks."""
    data = small_config(tmp_path)
    for key, value in edit.items():
        data[key] = {**data[key], **value} if isinstance(value, dict) and isinstance(data.get(key), dict) else value
    with pytest.raises(TrainConfigError, match=match):
        config_from_dict(data)


def test_resume_with_another_optimizer_or_schedule_is_refused(tmp_path: Path) -> None:
    """The restored optimizer state kept the old learning rate while config.yaml logged the new one;
    another schedule failed inside torch (KeyError 'max_lr')."""
    first = Trainer(config_from_dict(small_config(tmp_path, max_steps=2)), sources=[PlaneSource()])
    ck = first.train().checkpoints[-1]
    for section, value in (("optimizer", {"name": "adamw", "lr": 5e-4}), ("schedule", {"name": "onecycle"})):
        data = small_config(tmp_path / "r", max_steps=3)
        data[section] = value
        with pytest.raises(TrainConfigError, match=f"cannot resume with another {section}"):
            Trainer(config_from_dict(data), sources=[PlaneSource()], resume=ck)


def test_a_non_finite_gradient_skips_the_step_and_a_run_of_them_stops_training(tmp_path: Path) -> None:
    """A NaN loss used to reach the optimizer and make every weight NaN, training on to exit 0. Now the
    step is skipped (weights unchanged, schedule and data stream go on) and 10 in a row stop the run."""
    from cfpnet.errors import CFPNetError
    from cfpnet.train.loop import MAX_NONFINITE_STEPS

    trainer = Trainer(config_from_dict(small_config(tmp_path, max_steps=30, checkpoint_every=0)),
                      sources=[PlaneSource()])
    loss_fn = trainer.loss_fn

    def nan_on_step_2(pred, gt, mask):
        loss = loss_fn(pred, gt, mask)
        return loss * float("nan") if trainer.step == 1 else loss
    # (the model's BN statistics move in the forward; a skipped step puts them back too)

    trainer.loss_fn = nan_on_step_2
    batches = trainer._batches()
    trainer.train_step(batches)
    before = _weights(trainer.raw_model)
    trainer.train_step(batches)  # step 2: NaN
    after = _weights(trainer.raw_model)
    assert all(torch.equal(before[k], after[k]) for k in before) and trainer.step == 2
    assert trainer.nonfinite_steps == 1
    trainer.train_step(batches)  # step 3 trains again
    trained = _weights(trainer.raw_model)
    assert trainer.nonfinite_in_a_row == 0 and all(torch.isfinite(v).all() for v in trained.values())
    assert not all(torch.equal(after[k], v) for k, v in trained.items())

    trainer.loss_fn = lambda pred, gt, mask: loss_fn(pred, gt, mask) * float("nan")
    with pytest.raises(CFPNetError, match=f"training diverged: {MAX_NONFINITE_STEPS} steps in a row"):
        trainer.train()
    assert all(torch.isfinite(v).all() for v in _weights(trainer.raw_model).values())


def test_a_binary_training_config_is_a_config_error(tmp_path: Path) -> None:
    bad = tmp_path / "bin.yaml"
    bad.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(TrainConfigError, match="not UTF-8 text"):
        load_config(bad)


def test_resume_is_bit_exact(tmp_path: Path) -> None:
    """2N steps straight == N steps, a new process-like Trainer resumed from the checkpoint, N more."""
    src = [PlaneSource()]
    straight = Trainer(config_from_dict(small_config(tmp_path / "a", accumulate=2)), sources=src)
    full = straight.train()
    assert sorted(full.losses) == [1, 2, 3, 4, 5, 6]

    first = Trainer(config_from_dict(small_config(tmp_path / "b", accumulate=2)), sources=src)
    part = first.train(stop_at=3)
    assert part.step == 3 and part.checkpoints[-1].name == "step_0000003.safetensors"
    torch.manual_seed(12345)  # disturb the global RNGs: the resume must restore them
    np.random.seed(999)
    second = Trainer(
        config_from_dict(small_config(tmp_path / "b", accumulate=2)), sources=src, resume=part.checkpoints[-1]
    )
    assert second.step == 3
    rest = second.train()
    assert {**part.losses, **rest.losses} == full.losses  # exactly equal floats, step for step
    w_full, w_resumed = _weights(straight.raw_model), _weights(second.raw_model)
    assert all(torch.equal(w_full[k], w_resumed[k]) for k in w_full)
    a = straight.optimizer.state_dict()["state"]
    b = second.optimizer.state_dict()["state"]
    assert all(torch.equal(a[i]["exp_avg_sq"], b[i]["exp_avg_sq"]) for i in a)
    # the CSV log of the resumed run reads as one curve: steps 1..6 once each
    from cfpnet.train.logging import read_csv

    rows = read_csv(tmp_path / "b" / "run" / "train.csv")
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    assert [r["loss"] for r in rows] == pytest.approx([full.losses[s] for s in range(1, 7)], rel=1e-5)
    ck = tmp_path / "b" / "run" / "checkpoints"
    assert (ck / "latest.txt").read_text().strip() == "step_0000006"
    assert (tmp_path / "b" / "run" / "final.safetensors").is_file()


def test_resume_from_run_directory_and_bad_checkpoint(tmp_path: Path) -> None:
    from cfpnet.errors import CheckpointError

    cfg = small_config(tmp_path, max_steps=2, checkpoint_every=1)
    run_training(config_from_dict(cfg), sources=[PlaneSource()], stop_at=1)
    t = Trainer(config_from_dict(cfg), resume=tmp_path / "run", sources=[PlaneSource()])
    assert t.step == 1
    with pytest.raises(CheckpointError, match="not found"):
        Trainer(config_from_dict(cfg), resume=tmp_path / "nothing.safetensors", sources=[PlaneSource()])
    other = dict(cfg, model={**TINY_MODEL, "width": 0.25})
    with pytest.raises(CheckpointError, match="does not fit"):
        Trainer(config_from_dict(other), resume=tmp_path / "run", sources=[PlaneSource()])


# ---------------------------------------------------------------------------------------- learning


def test_short_training_lowers_validation_epe(tmp_path: Path) -> None:
    """About 10 s: 80 steps of the tiny network on plane pairs; validation EPE on 3 held-out pairs
    falls well below the untrained network's, and the logs/checkpoints are written."""
    cfg = small_config(tmp_path, max_steps=80, checkpoint_every=40, log_every=10)
    cfg["data"]["batch_size"] = 2
    cfg["validation"]["every"] = 40
    cfg["optimizer"]["lr"] = 3e-3
    cfg["schedule"] = {"name": "cosine", "warmup_steps": 5, "min_lr": 1e-4}
    trainer = Trainer(config_from_dict(cfg), sources=[PlaneSource()], validator=plane_validator())
    result = trainer.train()
    before, after = result.validations[0], result.validations[80]  # step 0: the untrained network
    assert sorted(result.validations) == [0, 40, 80]
    assert after["epe"] < 0.6 * before["epe"], (before, after)
    assert after["bad-3"] < before["bad-3"]
    run = tmp_path / "run"
    from cfpnet.train.logging import read_csv

    val = read_csv(run / "val.csv")
    assert [int(r["step"]) for r in val] == [0, 40, 80] and val[-1]["epe"] == pytest.approx(
        after["epe"], rel=1e-4
    )
    assert len(read_csv(run / "train.csv")) == 8
    from cfpnet.checkpoint import load_checkpoint

    model, _, meta = load_checkpoint(run / "final.safetensors")
    assert meta["iterations"] == 80 and meta["metrics"]["epe"] == pytest.approx(after["epe"])
    assert meta["training_data"] == ["planes"]


def test_amp_auto_is_bf16_only_where_the_cpu_computes_in_it(monkeypatch) -> None:
    """``train.amp: auto`` on a CPU: bf16 with native bf16 (AVX512-BF16/AMX), fp32 elsewhere: emulated bf16
    made a 192-disparity step take minutes instead of seconds on a 2-core AVX2 EPYC."""
    import cfpnet.train.loop as loop
    from cfpnet.precision import cpu_has_native_bf16

    cpu = torch.device("cpu")
    assert loop.resolve_amp("auto", cpu) == (torch.bfloat16 if cpu_has_native_bf16() else None)
    for native, expected in ((True, torch.bfloat16), (False, None)):
        monkeypatch.setattr(loop, "cpu_has_native_bf16", lambda native=native: native)
        assert loop.resolve_amp("auto", cpu) == expected
        assert loop.resolve_amp("bf16", cpu) == torch.bfloat16  # an explicit choice is kept
        assert loop.resolve_amp("none", cpu) is None


def test_summary_json_stays_json_when_validation_is_nan() -> None:
    """A diverged run's summary.json held the bare token NaN, which JSON readers refuse."""
    import json

    from cfpnet.train.loop import _strict_json

    doc = {"step": 3, "last_validation": {"epe": float("nan"), "bad": [1.0, float("inf")]}}
    assert json.loads(json.dumps(_strict_json(doc), allow_nan=False)) == {
        "step": 3, "last_validation": {"epe": None, "bad": [1.0, None]}}


def test_init_weights_start_a_fresh_run_from_a_checkpoints_tensors(tmp_path: Path) -> None:
    """``init_weights``: the network starts as the given checkpoint's (a fine-tuning run), at step 0 with
    a fresh optimizer; a resume restores its own tensors instead; unusable weights are config errors."""
    src = [PlaneSource()]
    first = run_training(config_from_dict(small_config(tmp_path / "a", max_steps=2, checkpoint_every=2)), sources=src)
    ckpt = first.checkpoints[-1]
    cfg = small_config(tmp_path / "b", max_steps=2, checkpoint_every=2)
    tuned = Trainer(config_from_dict({**cfg, "init_weights": str(ckpt)}), sources=src)
    fresh = Trainer(config_from_dict(cfg), sources=src)
    from cfpnet.checkpoint import load_checkpoint

    source, _, _ = load_checkpoint(ckpt)
    want, got, other = _weights(source), _weights(tuned.raw_model), _weights(fresh.raw_model)
    assert all(torch.equal(want[k], got[k].float()) for k in want)
    assert not all(torch.equal(want[k], other[k].float()) for k in want)
    assert tuned.step == 0 and not tuned.optimizer.state_dict()["state"]
    with pytest.raises(TrainConfigError, match="init_weights"):
        Trainer(config_from_dict({**cfg, "init_weights": str(tmp_path / "missing.safetensors")}), sources=src)
    wider = {**cfg, "model": {**TINY_MODEL, "width": 0.25}, "init_weights": str(ckpt)}
    with pytest.raises(TrainConfigError, match="init_weights"):
        Trainer(config_from_dict(wider), sources=src)
    with pytest.raises(TrainConfigError, match="init_weights"):
        config_from_dict({**cfg, "init_weights": ["a.safetensors"]})


MIDDLEBURY_2006 = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "middlebury2005_2006"


@pytest.mark.skipif(not MIDDLEBURY_2006.is_dir(), reason="../shared/data/middlebury2005_2006 is not present")
def test_dataset_source_with_mirrored_pairs_draws_both() -> None:
    """``mirrored: true`` on a dataset source doubles its scenes with the mirrored pairs."""
    from cfpnet.train.config import SourceConfig
    from cfpnet.train.mix import build_source

    plain = build_source(SourceConfig(type="dataset", path=str(MIDDLEBURY_2006)))
    both = build_source(SourceConfig(type="dataset", path=str(MIDDLEBURY_2006), mirrored=True))
    assert len(both.dataset) == 2 * len(plain.dataset) and "mirrored" in both.name
    rng = np.random.default_rng(0)
    names = {both.draw(rng)["meta"]["name"] for _ in range(40)}
    assert any(n.endswith("~mirrored") for n in names) and any(not n.endswith("~mirrored") for n in names)
