"""The pyramid ablation script runs all three variants under one budget and prints Table 2's columns."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]


def test_ablation_prints_table_for_every_pyramid(tmp_path: Path, capsys) -> None:
    sys.path.insert(0, str(REPO / "benchmarks"))
    n = torch.get_num_threads()
    try:
        import ablation_pyramids

        rc = ablation_pyramids.main(["--quick", "--steps", "2", "--val-pairs", "1", "--out", str(tmp_path)])
    finally:
        sys.path.remove(str(REPO / "benchmarks"))
        torch.set_num_threads(n)
    assert rc == 0
    out = capsys.readouterr().out
    header = next(line for line in out.splitlines() if line.startswith("pyramid"))
    for col in ("bad-1", "bad-3", "bad-5", "params", "train s", "fwd ms"):
        assert col in header
    rows = {
        line.split()[0]: line.split()
        for line in out.splitlines()
        if line.split()[:1] in (["cfsp"], ["spp"], ["aspp"]) and len(line.split()) == 9
    }
    assert set(rows) == {"cfsp", "spp", "aspp"}
    results = json.loads((tmp_path / "results.json").read_text())["results"]
    for name, r in results.items():
        assert 0 <= r["bad-5"] <= r["bad-3"] <= r["bad-1"] <= 100
        assert r["parameters"] > 0 and r["train_s"] > 0
        assert float(rows[name][1]) == round(r["bad-1"], 2)
    # the variants really differ in structure: full-size parameter counts are distinct, cfsp the paper's
    counts = {k: r["parameters_paper_size"] for k, r in results.items()}
    assert counts["cfsp"] == 4_532_738 and len(set(counts.values())) == 3
