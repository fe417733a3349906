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


def statuses(summary: dict) -> list[str]:
    return [r["status"] for r in summary["rows"]]


def test_a_changed_input_reruns_exactly_its_row(manifest, tmp_path, capsys):
    out = tmp_path / "out"
    assert batch(capsys, manifest, out).returncode == 0
    runs = {n: committed_run(out / n) for n in ("row0", "row1", "row2")}
    before = outputs(out / "row1")
    img = manifest.parent / "img"
    cv2.imwrite(str(img / "L1.png"), np.roll(cv2.imread(str(EXAMPLE / "im0.png")), 9, axis=1))  # an edited image
    res = batch(capsys, manifest, out, "--json")
    assert res.returncode == 0, res.stderr
    assert statuses(json.loads(res.stdout)) == ["skipped", "ok", "skipped"]
    assert committed_run(out / "row1") != runs["row1"] and outputs(out / "row1") != before
    assert committed_run(out / "row0") == runs["row0"] and committed_run(out / "row2") == runs["row2"]
    res = batch(capsys, manifest, out)  # unchanged now: nothing to do
    assert res.returncode == 0 and "0/3 rows processed, 3 skipped" in res.stdout, res.stdout
    # a manifest row pointing at other files under the same name: another calibration, then other images
    shutil.copy(manifest.parent / "calib.txt", manifest.parent / "calib2.txt")
    text = manifest.read_text()
    manifest.write_text(text.replace("calib.txt,img/L2.png", "calib2.txt,img/L2.png"))
    assert statuses(json.loads(batch(capsys, manifest, out, "--json").stdout)) == ["skipped", "skipped", "ok"]
    manifest.write_text(text.replace("img/L0.png,img/R0.png", "img/L1.png,img/R1.png"))
    summary = json.loads(batch(capsys, manifest, out, "--json").stdout)
    assert statuses(summary) == ["ok", "skipped", "ok"]  # row0 now, row2 back to calib.txt
    assert outputs(out / "row0") == outputs(out / "row1")


def test_changed_options_rerun_every_row_and_neutral_ones_do_not(manifest, tmp_path, capsys):
    out = tmp_path / "out"
    assert batch(capsys, manifest, out).returncode == 0
    res = batch(capsys, manifest, out, "--mesh", "--cloud-format", "xyz")
    assert res.returncode == 0 and "3/3 rows processed, 0 skipped" in res.stdout, res.stdout
    for n in ("row0", "row1", "row2"):  # the requested outputs, and not the old ones
        assert (out / n / "mesh.ply").is_file() and (out / n / "cloud.xyz").is_file()
        assert not (out / n / "cloud.ply").exists()
    res = batch(capsys, manifest, out, "--mesh", "--cloud-format", "xyz", "--max-pixels", "200000000")
    assert res.returncode == 0 and "0/3 rows processed, 3 skipped" in res.stdout, res.stdout
    res = batch(capsys, manifest, out)  # back to the defaults: the outputs are not those
    assert "3/3 rows processed" in res.stdout and not (out / "row0" / "mesh.ply").exists()


def test_a_committed_run_without_a_matching_fingerprint_is_redone(manifest, tmp_path, capsys):
    from stereopipe.batch.fingerprint import RECORD

    out = tmp_path / "out"
    assert batch(capsys, manifest, out).returncode == 0
    (out / "row0" / META / RECORD).unlink()  # a row committed by an older batch (no fingerprint)
    img = manifest.parent / "img"
    assert run_main(capsys, "process", manifest.parent / "calib.txt", img / "L0.png", img / "R0.png",
                    "-o", out / "row2", "--method", "sgm", "--mesh").returncode == 0  # not the batch's run
    summary = json.loads(batch(capsys, manifest, out, "--json").stdout)
    assert statuses(summary) == ["ok", "skipped", "ok"]
    assert not (out / "row2" / "mesh.ply").exists()


def test_a_users_files_in_out_are_refused_and_kept(manifest, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.json").write_text("mine")  # the batch's own summary name: refused before any row
    res = batch(capsys, manifest, out)
    assert res.returncode == 1 and f"{out / 'report.json'} exists and was not written by stereopipe" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert sorted(p.name for p in out.iterdir()) == ["report.json"] and (out / "report.json").read_text() == "mine"
    (out / "report.json").unlink()
    gt = out / "row1" / "disparity.pfm"  # a user's ground truth in a row's folder: that row fails, kept
    gt.parent.mkdir()
    shutil.copy(EXAMPLE / "disp0GT.pfm", gt)
    res = batch(capsys, manifest, out)
    assert res.returncode == 3, res.stderr
    assert f"failed row1 (line 3): {gt} exists and was not written by stereopipe" in res.stderr, res.stderr
    assert gt.read_bytes() == (EXAMPLE / "disp0GT.pfm").read_bytes()
    assert sorted(p.name for p in gt.parent.iterdir()) == ["disparity.pfm"]
    assert committed_run(out / "row0") is not None and committed_run(out / "row2") is not None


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


@pytest.mark.slow
def test_ray_engine_reruns_changed_rows(manifest, tmp_path, capsys, local_ray):
    out = tmp_path / "ray"
    assert batch(capsys, manifest, out, "--engine", "ray").returncode == 0
    img = manifest.parent / "img"
    cv2.imwrite(str(img / "R2.png"), np.roll(cv2.imread(str(EXAMPLE / "im1.png")), 3, axis=1))
    summary = json.loads(batch(capsys, manifest, out, "--engine", "ray", "--json").stdout)
    assert statuses(summary) == ["skipped", "skipped", "ok"]
    summary = json.loads(batch(capsys, manifest, out, "--engine", "ray", "--json", "--ascii").stdout)
    assert statuses(summary) == ["ok", "ok", "ok"]
    summary = json.loads(batch(capsys, manifest, out, "--engine", "ray", "--json", "--ascii").stdout)
    assert statuses(summary) == ["skipped", "skipped", "skipped"]


def test_a_row_named_as_a_process_runs_frame_folder_is_refused(manifest, tmp_path, capsys):
    out = tmp_path / "out"
    img = manifest.parent / "img"
    for side in ("L", "R"):  # a sequence whose frame folders are row0 and row1
        (tmp_path / side).mkdir()
        for n in ("row0", "row1"):
            shutil.copy(img / f"{side}0.png", tmp_path / side / f"{n}.png")
    assert run_main(capsys, "process", manifest.parent / "calib.txt", tmp_path / "L", tmp_path / "R", "-o", out,
                    "--method", "sgm").returncode == 0
    before = outputs(out)
    res = batch(capsys, manifest, out)
    assert res.returncode == 1 and f"{out / 'row0'} is an output of an earlier `stereopipe process` run" in res.stderr
    assert outputs(out) == before and not (out / "row2").exists()


def test_the_fingerprint_covers_every_input_and_only_output_options(tmp_path):
    import os

    from stereopipe.batch.fingerprint import row_fingerprint
    from stereopipe.batch.manifest import ManifestRow
    from stereopipe.config import ProcessConfig

    for n in ("left.yaml", "right.yaml", "L.png", "R.png", "w.safetensors"):
        (tmp_path / n).write_text(n)
    folder = tmp_path / "rig"
    folder.mkdir()
    (folder / "calib.txt").write_text("c")
    config = ProcessConfig()
    rows = [ManifestRow(2, "r", tmp_path / "left.yaml", tmp_path / "L.png", tmp_path / "R.png"),
            ManifestRow(2, "r", folder, tmp_path / "L.png", tmp_path / "R.png")]
    weights = config.replace(pipeline=config.pipeline.override("disparity", weights=str(tmp_path / "w.safetensors")))
    before = [row_fingerprint(row, c) for row in rows for c in (config, weights)]
    assert len(set(before)) == 4
    assert row_fingerprint(rows[0], config.replace(overlap=False, max_pixels=64)) == before[0]  # same outputs
    assert row_fingerprint(rows[0], config.replace(ascii_ply=True)) != before[0]
    for changed in ("right.yaml", "rig/calib.txt", "R.png", "w.safetensors"):  # a ROS pair's partner too
        st = os.stat(tmp_path / changed)
        os.utime(tmp_path / changed, ns=(st.st_atime_ns, st.st_mtime_ns + 1))
        after = [row_fingerprint(row, c) for row in rows for c in (config, weights)]
        assert after != before, changed
        before = after
    (folder / "extra.yml").write_text("x")  # a folder's files decide which one is read
    assert row_fingerprint(rows[1], config) != before[2]
