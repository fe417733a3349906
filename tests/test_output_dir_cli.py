"""`stereopipe process` and the output folder: a user's item under an output's name is refused and kept
(single pair and sequence), stereopipe's own outputs are replaced, and an empty -o is a usage error."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from conftest import run_main

from stereopipe.output_dir import META, committed_run
from tests.conftest import EXAMPLE

CALIB, LEFT, RIGHT = EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png"


def tree(out: Path) -> dict[str, str]:
    """Every entry under ``out`` except stereopipe's runs (links by target, files by content)."""
    entries = {}
    for p in sorted(out.rglob("*")):
        key = str(p.relative_to(out))
        if key.startswith(os.path.join(META, "runs")):
            continue
        entries[key] = ("-> " + os.readlink(p) if p.is_symlink() else
                        p.read_bytes().hex()[:64] if p.is_file() else "/")
    return entries


def process(capsys, out: object, *args: object):
    return run_main(capsys, "process", CALIB, LEFT, RIGHT, "-o", out, "--method", "sgm", *args)


def refused(res, *paths: Path) -> None:
    assert res.returncode == 1, res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
    for p in paths:
        assert str(p) in res.stderr, res.stderr
    assert "not written by stereopipe; move" in res.stderr and "choose another output folder" in res.stderr


@pytest.mark.parametrize("name", ["depth.png", "report.json", "cloud.ply", "disparity.pfm"])
def test_a_users_item_with_an_output_name_is_refused_and_kept(tmp_path, capsys, name):
    out = tmp_path / "OUT"
    (out / name / "sub").mkdir(parents=True) if name == "depth.png" else out.mkdir()
    data = out / name / "sub" / "data.txt" if name == "depth.png" else out / name
    data.write_text("precious")
    (out / "notes.txt").write_text("mine")
    before = tree(out)
    refused(process(capsys, out), out / name)
    assert data.read_text() == "precious"
    assert tree(out) == before  # nothing written, moved or deleted; no .stereopipe left


def test_own_outputs_are_replaced_but_a_file_put_in_their_place_is_not(tmp_path, capsys):
    out = tmp_path / "OUT"
    assert process(capsys, out).returncode == 0
    first = committed_run(out)
    assert process(capsys, out, "--cloud-format", "xyz").returncode == 0  # a re-run replaces its own outputs
    assert committed_run(out) != first and (out / "cloud.xyz").is_file() and not (out / "cloud.ply").exists()
    (out / "disparity.pfm").unlink()
    shutil.copy(EXAMPLE / "disp0GT.pfm", out / "disparity.pfm")  # the user's ground truth, kept beside
    before, run = tree(out), committed_run(out)
    refused(process(capsys, out), out / "disparity.pfm")
    assert tree(out) == before and committed_run(out) == run  # the previous run still the visible one
    assert (out / "disparity.pfm").read_bytes() == (EXAMPLE / "disp0GT.pfm").read_bytes()


def test_a_sequence_refuses_a_users_folder_with_a_frame_name(tmp_path, capsys):
    for side, src in (("L", LEFT), ("R", RIGHT)):
        (tmp_path / side).mkdir()
        for n in ("f0", "f1"):
            shutil.copy(src, tmp_path / side / f"{n}.png")
    out = tmp_path / "OUT"
    (out / "f1").mkdir(parents=True)
    (out / "f1" / "data.txt").write_text("precious")
    before = tree(out)
    res = run_main(capsys, "process", CALIB, tmp_path / "L", tmp_path / "R", "-o", out, "--method", "sgm")
    refused(res, out / "f1")
    assert tree(out) == before


@pytest.mark.parametrize("args", [("-o", ""), ("--out=",)])
def test_an_empty_output_path_is_a_usage_error(tmp_path, capsys, monkeypatch, args):
    monkeypatch.chdir(tmp_path)
    res = run_main(capsys, "process", CALIB, LEFT, RIGHT, *args, "--method", "sgm")
    assert res.returncode == 2 and "empty path" in res.stderr, res.stderr
    manifest = tmp_path / "pairs.csv"
    manifest.write_text(f"calib,left,right\n{CALIB},{LEFT},{RIGHT}\n")
    res = run_main(capsys, "batch", manifest, *args, "--method", "sgm")
    assert res.returncode == 2 and "empty path" in res.stderr, res.stderr
    for command in (("eval", LEFT.parent), ("process-bag", tmp_path / "x.bag")):
        res = run_main(capsys, *command, *args)
        assert res.returncode == 2 and "empty path" in res.stderr, (command, res.stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pairs.csv"]  # nothing written into the cwd


def test_a_users_file_under_a_name_every_pair_writes_is_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "OUT"
    (out / "report.html").mkdir(parents=True)
    res = run_main(capsys, "process", CALIB, LEFT, RIGHT, "-o", out, "--method", "sgm", "-v")
    assert res.returncode == 1 and "report.html exists and was not written by stereopipe" in res.stderr
    assert "sgm:" not in res.stderr + res.stdout  # refused before matching
    assert sorted(p.name for p in out.iterdir()) == ["report.html"]
