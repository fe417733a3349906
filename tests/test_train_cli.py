"""``stereopipe train`` / ``python -m cfpnet.train`` end to end on the project's own data sources.

A 2-step run mixes the synthetic generator with crops of real Middlebury 2005/2006 scenes (by path and
family), validates on one real scene and two synthetic pairs, checkpoints, then a second invocation
resumes from the run directory. Bad configs fail with one line naming the file and field.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

from cfpnet.train.logging import read_csv
from stereopipe.cli import main


@pytest.fixture(autouse=True)
def one_thread():
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def _config(tmp_path: Path, middlebury: Path) -> Path:
    cfg = {
        "seed": 2,
        "model": {"width": 0.125, "max_disparity": 32, "blocks": [1, 1, 1]},
        "data": {
            "crop": [64, 96],
            "batch_size": 2,
            "sources": [
                {"type": "synthetic", "weight": 1.0},
                {"type": "dataset", "path": str(middlebury), "family": "middlebury2005_2006", "weight": 1.0},
            ],
        },
        "validation": {
            "every": 0,
            "at_start": False,
            "synthetic": {"count": 2, "size": [64, 96]},
            "datasets": [{"type": "dataset", "path": str(middlebury / "Aloe")}],
        },
        "optimizer": {"name": "adam", "lr": 1e-3},
        "schedule": {"name": "step", "step_size": 1, "gamma": 0.5},
        "train": {"max_steps": 2, "checkpoint_every": 1, "log_every": 1, "threads": 1, "progress": False},
    }
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def test_cli_trains_mixed_sources_and_resumes(tmp_path: Path, shared_data: Path, capsys) -> None:
    middlebury = shared_data / "middlebury2005_2006"
    if not (middlebury / "Aloe").is_dir():
        pytest.skip(f"real data not available: {middlebury / 'Aloe'}")
    cfg = _config(tmp_path, middlebury)
    out = tmp_path / "run"
    main(["train", str(cfg), "--out", str(out), "--stop-at", "1"])
    assert "trained to step 1" in capsys.readouterr().out
    assert (out / "checkpoints" / "latest.txt").read_text().strip() == "step_0000001"
    main(["train", str(cfg), "--resume", str(out)])
    assert "trained to step 2" in capsys.readouterr().out
    assert [int(r["step"]) for r in read_csv(out / "train.csv")] == [1, 2]
    val = read_csv(out / "val.csv")
    assert [int(r["step"]) for r in val] == [2]  # every: 0 = at the end only
    assert 0 < val[-1]["epe"] < 32 and val[-1]["density"] == 1.0
    assert list((out / "tb").glob("events.out.tfevents.*"))
    from cfpnet.checkpoint import read_checkpoint_metadata

    meta = read_checkpoint_metadata(out / "final.safetensors")
    assert meta["iterations"] == 2 and meta["training_data"][0] == "synthetic"
    assert "middlebury2005_2006" in meta["training_data"][1]


def test_cli_reports_config_errors_in_one_line(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("schedule: {name: cosine, warmup_steps: 10}\ntrain: {max_steps: 5}\n")
    with pytest.raises(SystemExit) as exc:
        main(["train", str(bad)])
    assert exc.value.code == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.yaml" in err and "schedule.warmup_steps" in err
    bad.write_text("model: {width: 0.1, pyramid: fpn}\n")
    with pytest.raises(SystemExit):
        main(["train", str(bad)])
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "'model'" in err and "pyramid" in err
    with pytest.raises(SystemExit):
        main(["train", str(tmp_path / "none.yaml")])
    assert "not found" in capsys.readouterr().err


def test_an_unusable_export_dir_is_refused_before_the_first_step(tmp_path: Path, capsys) -> None:
    """train.export_dir naming a file was found only at the first checkpoint (after the first interval of
    training); now before any step, in one line, with nothing trained."""
    taken = tmp_path / "taken"
    taken.write_text("a file, not a folder\n")
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump({
        "seed": 2, "model": {"width": 0.125, "max_disparity": 32, "blocks": [1, 1, 1]},
        "data": {"crop": [64, 96], "batch_size": 1, "sources": [{"type": "synthetic", "weight": 1.0}]},
        "validation": {"every": 0, "at_start": False, "synthetic": {"count": 1, "size": [64, 96]}},
        "train": {"max_steps": 1, "threads": 1, "progress": False, "export_dir": str(taken / "weights")},
    }))
    with pytest.raises(SystemExit) as exc:
        main(["train", str(cfg), "--out", str(tmp_path / "run")])
    assert exc.value.code == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "train.export_dir" in err and "cannot create" in err, err
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_python_m_cfpnet_train_entry_point(tmp_path: Path, capsys) -> None:
    from cfpnet.train.__main__ import main as module_main

    with pytest.raises(SystemExit) as exc:
        module_main(["--help"])
    assert exc.value.code == 0 and "--resume" in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    bad.write_text("data: {batch_size: 0}\n")
    assert module_main([str(bad)]) == 1
    assert "data.batch_size" in capsys.readouterr().err


def test_shipped_training_configs_are_valid() -> None:
    from cfpnet.config import CFPNetConfig
    from cfpnet.train.config import load_config

    repo = Path(__file__).resolve().parents[1]
    names = sorted(p.name for p in (repo / "configs" / "train").glob("*.yaml"))
    assert {"smoke.yaml", "cpu.yaml"} <= set(names)
    for name in names:
        cfg = load_config(repo / "configs" / "train" / name)
        model = CFPNetConfig.from_dict(dict(cfg.model))
        assert all(c % 32 == 0 for c in cfg.data.crop), name  # the network's size multiple: no padding
        assert model.max_disparity % 32 == 0
    cpu = load_config(repo / "configs" / "train" / "cpu.yaml")
    assert cpu.data.crop == (256, 320) and cpu.model["max_disparity"] == 96 and cpu.train.amp == "auto"
