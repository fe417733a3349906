"""The lent-GPU training recipe (scripts/gpu_train.sh + configs/train/gpu_paper.yaml), run on the CPU with
its tiny smoke config: a time budget fits the schedule, timed checkpoints export float16 weights."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import torch

import cfpnet
from cfpnet.train.config import load_config

REPO = Path(__file__).resolve().parents[1]


def test_gpu_config_is_the_papers_network_with_a_time_budget() -> None:
    cfg = load_config(REPO / "configs/train/gpu_paper.yaml")
    net = cfpnet.CFPNetConfig.from_dict(cfg.model)
    assert net == cfpnet.CFPNetConfig() and net.max_disparity >= 192
    assert cfg.train.time_budget_s <= 12 * 60 and cfg.train.checkpoint_every_s <= 120
    assert cfg.data.num_workers >= 8 and cfg.validation.datasets == []  # ../shared does not travel


def test_smoke_run_exports_weights_within_its_budget(tmp_path: Path) -> None:
    out = tmp_path / "out"
    env = {**os.environ, "OUT": str(out), "TIME_BUDGET_S": "8"}
    res = subprocess.run(["bash", str(REPO / "scripts/gpu_train.sh"), "--smoke"], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "max_steps 100000 ->" in res.stdout  # the budget, not the step count, ended the run
    weights = sorted(out.glob("weights_step_*.safetensors"))
    assert 1 <= len(weights) <= 2 and (out / "train.csv").is_file() and (out / "device.txt").is_file()
    model = cfpnet.load(weights[-1])
    assert next(model.parameters()).dtype == torch.float32  # float16 on disk, float32 when loaded
    steps = int(weights[-1].stem.rsplit("_", 1)[1])
    assert steps > 5 and model.metadata["iterations"] == steps
