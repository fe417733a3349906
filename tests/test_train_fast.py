"""The trainer's fast training path (``train.fast``) gives the plain modules' losses step for step, and
the loop options ``train.fast`` / ``train.compile`` are part of the checked config."""

from __future__ import annotations

import pytest

from cfpnet.train.config import TrainConfigError, config_from_dict
from cfpnet.train.loop import Trainer, Validator

pytestmark = pytest.mark.usefixtures("one_thread")


def _cfg(tmp_path, fast: bool) -> dict:
    return {
        "seed": 3,
        "out_dir": str(tmp_path / ("fast" if fast else "plain")),
        "model": {"width": 0.125, "max_disparity": 32, "blocks": [1, 1, 1], "upsampling": "trilinear"},
        "data": {"crop": [64, 96], "batch_size": 2, "num_workers": 0,
                 "sources": [{"type": "synthetic", "options": {"style": "realistic", "photo_dirs": []}}]},
        "validation": {"every": 0, "synthetic": None},
        "optimizer": {"name": "adamw", "lr": 1e-3},
        "schedule": {"name": "constant", "warmup_steps": 0},
        "train": {"max_steps": 3, "amp": "none", "fast": fast, "progress": False, "tensorboard": False,
                  "checkpoint_every": 0},
    }


def test_fast_and_plain_training_give_the_same_losses(tmp_path) -> None:
    losses = {}
    for fast in (False, True):
        trainer = Trainer(config_from_dict(_cfg(tmp_path, fast)), validator=Validator([], 32))
        assert trainer.raw_model.fast_training is fast
        it = trainer._batches()
        trainer.model.train()
        losses[fast] = [trainer.train_step(it) for _ in range(3)]
    # the same function, float32: equal to rounding at the start, and still close after two AdamW steps
    assert losses[True][0] == pytest.approx(losses[False][0], rel=1e-5)
    assert losses[True] == pytest.approx(losses[False], rel=1e-3)


def test_loop_options_are_checked(tmp_path) -> None:
    cfg = _cfg(tmp_path, True)
    cfg["train"]["compile"] = True
    assert config_from_dict(cfg).train.compile is True
    cfg["train"]["fast"] = "yes please"
    with pytest.raises(TrainConfigError):
        config_from_dict(cfg)


def test_cross_entropy_loss_is_added_and_checked(tmp_path) -> None:
    """``loss.ce_weight`` adds the distribution loss: the first step's loss grows by it (same weights,
    same batch), training still runs, and the option is checked."""
    first = {}
    for w in (0.0, 0.5):
        cfg = _cfg(tmp_path, True)
        cfg["out_dir"] = str(tmp_path / f"ce{w}")
        cfg["loss"] = {"ce_weight": w, "ce_scale": 1.0}
        trainer = Trainer(config_from_dict(cfg), validator=Validator([], 32))
        it = trainer._batches()
        trainer.model.train()
        first[w] = [trainer.train_step(it) for _ in range(2)]
    assert first[0.5][0] > first[0.0][0] + 0.5  # a cross-entropy of a few nats at the start, x 0.5
    assert all(v == v and v < 1e4 for v in first[0.5])
    cfg = _cfg(tmp_path, False)
    cfg["loss"] = {"ce_weight": 0.5}
    with pytest.raises(TrainConfigError, match="fast training path"):
        config_from_dict(cfg)
    cfg["loss"] = {"ce_weight": -1.0}
    with pytest.raises(TrainConfigError, match="loss.ce_weight"):
        config_from_dict(cfg)
