"""`stereopipe batch`: a manifest's rows written as `process` writes them, resumable, a broken row isolated,
bad manifests refused with one line, and the Ray engine (a local cluster) writing what the local one does."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_main

from stereopipe.output_dir import META, committed_run
from tests.conftest import EXAMPLE


def _normalised(path: Path) -> object:
    """A file's content without what differs from run to run (timings, the per-stage time figure)."""
    if path.name == "report.json":
        def strip(d: object) -> object:
            if isinstance(d, dict):
                return {k: strip(v) for k, v in d.items()
                        if k not in ("timings_s", "timings", "time_s", "memory_limit_bytes")}
            return [strip(v) for v in d] if isinstance(d, list) else d
        return strip(json.loads(path.read_text()))
    if path.suffix == ".html":
        text = re.sub(r'Plotly\.newPlot\("fig-timings".*?</script>', "", path.read_text(), flags=re.S)
        return re.sub(r"\d+(?:\.\d+)? s\b", "", text)
    return path.read_bytes()


def outputs(folder: Path) -> dict[str, object]:
    """Every file of the committed run of an output folder, normalised."""
    run = committed_run(folder)
    assert run is not None, f"{folder} holds no complete run"
    return {str(p.relative_to(run)): _normalised(p) for p in sorted(run.rglob("*")) if p.is_file()}


@pytest.fixture
def manifest(tmp_path: Path) -> Path:
    """Three rows (shifted copies of the bundled pair, distinct frames), paths relative to the manifest."""
    shutil.copy(EXAMPLE / "calib.txt", tmp_path / "calib.txt")
    (tmp_path / "img").mkdir()
    left, right = (cv2.imread(str(EXAMPLE / n)) for n in ("im0.png", "im1.png"))
    lines = ["calib,left,right,name"]
    for i in range(3):
        for side, img in (("L", left), ("R", right)):
            cv2.imwrite(str(tmp_path / "img" / f"{side}{i}.png"), np.roll(img, 4 * i, axis=1))
        lines.append(f"calib.txt,img/L{i}.png,img/R{i}.png,row{i}")
    path = tmp_path / "pairs.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def batch(capsys, manifest: Path, out: Path, *args: object):
    return run_main(capsys, "batch", manifest, "-o", out, "--method", "sgm", *args)


def test_local_engine_writes_each_row_as_process_does(manifest, tmp_path, capsys):
    out = tmp_path / "out"
    res = batch(capsys, manifest, out, "--json")
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert (summary["total"], summary["processed"], summary["skipped"], summary["failed"]) == (3, 3, 0, 0)
    assert [r["name"] for r in summary["rows"]] == ["row0", "row1", "row2"]
    assert json.loads((out / "report.json").read_text())["rows"][1]["status"] == "ok"
    img = manifest.parent / "img"
    ref = tmp_path / "ref"
    assert run_main(capsys, "process", manifest.parent / "calib.txt", img / "L1.png", img / "R1.png", "-o", ref,
                    "--method", "sgm").returncode == 0
    assert outputs(out / "row1") == outputs(ref)  # exactly what `process` writes for that pair
    assert outputs(out / "row0") != outputs(out / "row1")


def test_rerun_skips_complete_rows_and_redoes_an_interrupted_one(manifest, tmp_path, capsys):
    out = tmp_path / "out"
    assert batch(capsys, manifest, out).returncode == 0
    runs = {n: committed_run(out / n) for n in ("row0", "row1", "row2")}
    res = batch(capsys, manifest, out, "--json")
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert (summary["processed"], summary["skipped"]) == (0, 3)
    assert {n: committed_run(out / n) for n in runs} == runs  # nothing rewritten
    # row1 as a killed run leaves it: a staged, uncommitted run and no outputs
    shutil.rmtree(out / "row1")
    (out / "row1" / META / "runs" / "killed-run").mkdir(parents=True)
    (out / "row1" / META / "runs" / "killed-run" / "disparity.pfm").write_bytes(b"half")
    summary = json.loads(batch(capsys, manifest, out, "--json").stdout)
    assert [r["status"] for r in summary["rows"]] == ["skipped", "ok", "skipped"]
    assert committed_run(out / "row1") is not None and not (out / "row1" / META / "runs" / "killed-run").exists()
    summary = json.loads(batch(capsys, manifest, out, "--json", "--redo").stdout)
    assert summary["processed"] == 3


def test_a_broken_row_does_not_stop_the_others(manifest, tmp_path, capsys):
    (manifest.parent / "img" / "L1.png").write_bytes(b"not a png")
    out = tmp_path / "out"
    res = batch(capsys, manifest, out)
    assert res.returncode == 3, res.stderr  # some rows failed, the others were written
    assert "failed row1 (line 3)" in res.stderr and "L1.png" in res.stderr
    assert "2/3 rows processed" in res.stdout
    summary = json.loads((out / "report.json").read_text())
    assert [r["status"] for r in summary["rows"]] == ["ok", "failed", "ok"]
    assert not (out / "row1").exists()
    assert committed_run(out / "row2") is not None


@pytest.mark.parametrize("text, message", [
    ("", "empty manifest"),
    ("calib.txt,img/L0.png,img/R0.png\n", "no header"),
    ("calib,left\ncalib.txt,img/L0.png\n", "missing column(s) 'right'"),
    ("calib,left,right,nmae\ncalib.txt,img/L0.png,img/R0.png,x\n", "unknown column(s) 'nmae'"),
    ("calib,left,right\n", "no rows"),
    ("calib,left,right\ncalib.txt,img/L0.png\n", "line 2: 2 cell(s), expected 3"),
    ("calib,left,right,name\ncalib.txt,img/L0.png,img/R0.png,a\ncalib.txt,img/L1.png,img/R1.png,a\n",
     "lines 2 and 3 both have the name 'a'"),
    ("calib,left,right\ncalib.txt,img/L0.png,img/R0.png\ncalib.txt,img/L0.png,img/R1.png\n",
     "add a 'name' column"),
    ("calib,left,right\ncalib.txt,img/L9.png,img/R0.png\n", "line 2: left image 'img/L9.png' not found"),
    ("calib,left,right\nnone.txt,img/L0.png,img/R0.png\n", "calibration 'none.txt' not found"),
    ("calib,left,right,name\ncalib.txt,img/L0.png,img/R0.png,../up\n", "not a single folder name"),
    ("calib,left,right,name\ncalib.txt,img/L0.png,img/R0.png,report.json\n", "batch's own files"),
])
def test_bad_manifest_one_line_and_nothing_written(manifest, tmp_path, capsys, text, message):
    manifest.write_text(text)
    out = tmp_path / "out"
    res = batch(capsys, manifest, out)
    assert res.returncode == 1, res.stderr
    assert message in res.stderr and str(manifest) in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
    assert not out.exists()


def test_missing_manifest_and_usage_errors(manifest, tmp_path, capsys):
    res = batch(capsys, tmp_path / "none.csv", tmp_path / "out")
    assert res.returncode == 1 and "no such manifest file" in res.stderr
    assert batch(capsys, manifest, tmp_path / "out", "--address", "auto").returncode == 2
    assert batch(capsys, manifest, tmp_path / "out", "--workers", "2").returncode == 2
    assert batch(capsys, manifest, tmp_path / "out", "--engine", "ray", "--workers", "0").returncode == 2
    assert run_main(capsys, "batch", manifest).returncode == 2  # -o is required
    assert not (tmp_path / "out").exists()


@pytest.fixture
def local_ray():
    """A local Ray cluster of 2 CPUs in this process (ray.init replaces the SIGTERM handler: restored)."""
    import signal

    ray = pytest.importorskip("ray", reason="the Ray engine test needs Ray: pip install 'stereopipe[ray]'")
    sigterm = signal.getsignal(signal.SIGTERM)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()
    signal.signal(signal.SIGTERM, sigterm)


@pytest.mark.slow
def test_ray_engine_writes_what_the_local_engine_writes(manifest, tmp_path, capsys, local_ray):
    (manifest.parent / "img" / "R2.png").write_bytes(b"broken")
    local, distributed = tmp_path / "local", tmp_path / "ray"
    assert batch(capsys, manifest, local).returncode == 3
    res = batch(capsys, manifest, distributed, "--engine", "ray", "--json")
    assert res.returncode == 3, res.stderr
    summary = json.loads(res.stdout)
    assert summary["engine"] == "ray" and summary["workers"] == 2
    assert [r["status"] for r in summary["rows"]] == ["ok", "ok", "failed"]
    assert "R2.png" in summary["rows"][2]["error"]
    for name in ("row0", "row1"):
        assert outputs(distributed / name) == outputs(local / name)
    assert not (distributed / "row2").exists()
    # resumable on Ray too: the complete rows are skipped, the broken one tried again
    summary = json.loads(batch(capsys, manifest, distributed, "--engine", "ray", "--json").stdout)
    assert [r["status"] for r in summary["rows"]] == ["skipped", "skipped", "failed"]


def test_a_worker_builds_its_pipeline_once(manifest, tmp_path, monkeypatch):
    from stereopipe.batch import BatchWorker, read_manifest
    from stereopipe.batch.ray_engine import wants_gpu
    from stereopipe.config import ProcessConfig
    from stereopipe.pipeline import Pipeline

    built = []
    original = Pipeline.from_config.__func__
    monkeypatch.setattr(Pipeline, "from_config", classmethod(lambda cls, c: built.append(c) or original(cls, c)))
    config = ProcessConfig()
    config = config.replace(pipeline=config.pipeline.override("disparity", method="sgm"))
    worker = BatchWorker(config)
    assert worker.ready() is None
    entries = [worker.run(row, str(tmp_path / "out")) for row in read_manifest(manifest)]
    assert [e["status"] for e in entries] == ["ok"] * 3 and len(built) == 1  # one pipeline for every row
    assert not wants_gpu(config)
    assert wants_gpu(config.replace(pipeline=config.pipeline.override("disparity", device="cuda")))
