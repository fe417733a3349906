"""Property-based tests: random and mutated files give the project's own error classes, nothing else.

Readers under test: every calibration format (through ``calib.load_calibration``, which picks the reader
from the content), the PFM disparity reader and the pipeline-configuration loader. Seeds are real files
(the bundled example, the test data, files the writers produce); hypothesis mutates their bytes.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis", reason="hypothesis is in the test extras")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from calib import CalibrationError, StereoCalibration, load_calibration, save_calibration  # noqa: E402
from cfpnet.data.disparity_io import read_disparity, write_pfm  # noqa: E402
from cfpnet.errors import CFPNetError  # noqa: E402
from stereopipe.errors import StereopipeError  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
FUZZ = settings(max_examples=120, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _seed_calibrations() -> list[tuple[str, bytes]]:
    seeds = [("calib.txt", (REPO / "examples/teddy/calib.txt").read_bytes())]
    for p in sorted((REPO / "tests/data/calib").iterdir()):
        seeds.append((p.name, p.read_bytes()))
    rig = load_calibration(REPO / "examples/teddy/calib.txt")
    with tempfile.TemporaryDirectory() as d:
        for fmt, name in (("stereopipe", "rig.yaml"), ("opencv", "stereo.yml")):
            path = save_calibration(rig, Path(d) / name, fmt=fmt)
            seeds.append((name, path.read_bytes()))
    return seeds


SEEDS = _seed_calibrations()


def _mutate(data: bytes, edits: list[tuple[int, int, bytes]]) -> bytes:
    out = bytearray(data)
    for pos, cut, insert in edits:
        pos = pos % (len(out) + 1)
        out[pos:pos + cut] = insert
    return bytes(out)


EDITS = st.lists(st.tuples(st.integers(0, 1 << 16), st.integers(0, 8), st.binary(max_size=8)), min_size=1,
                 max_size=6)
TOKENS = st.lists(st.sampled_from(
    [b"0", b"-1", b"1e308", b"nan", b"inf", b"[", b"]", b"{", b"}", b":", b",", b" ", b"\n", b";", b"=",
     b"!!python/object:os.system", b"%YAML:1.0\n", b"---\n", b"rows: 3", b"data: [", b"&a", b"*a", b"\xff"]),
    max_size=40).map(b"".join)


def _load(name: str, data: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / name
        path.write_bytes(data)
        try:
            result = load_calibration(path, image_size=(640, 480))
        except CalibrationError:
            return
        assert isinstance(result, StereoCalibration)


@FUZZ
@given(seed=st.sampled_from(range(len(SEEDS))), edits=EDITS)
def test_mutated_calibration_files(seed: int, edits) -> None:
    name, data = SEEDS[seed]
    _load(name, _mutate(data, edits))


@FUZZ
@given(seed=st.sampled_from(range(len(SEEDS))), junk=st.one_of(st.binary(max_size=300), TOKENS))
def test_random_calibration_files(seed: int, junk: bytes) -> None:
    name, data = SEEDS[seed]
    _load(name, junk)
    _load(name, data[: len(data) // 2] + junk)


def _pfm_seed() -> bytes:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "d.pfm"
        write_pfm(p, np.arange(12, dtype=np.float32).reshape(3, 4))
        return p.read_bytes()


PFM = _pfm_seed()


@FUZZ
@given(edits=EDITS, junk=st.binary(max_size=64))
def test_mutated_pfm_files(edits, junk: bytes) -> None:
    for data in (_mutate(PFM, edits), junk, b"Pf\n" + junk):
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "x.pfm"
            p.write_bytes(data)
            try:
                arr = read_disparity(p)
            except CFPNetError:
                continue
            assert arr.dtype == np.float32


YAML_VALUES = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
              st.text(max_size=12), st.sampled_from(["rectify", "disparity", "depth", "pointcloud", "mesh",
                                                     "sgm", "cfpnet", "auto", "stages", "method"])),
    lambda children: st.one_of(st.lists(children, max_size=4),
                               st.dictionaries(st.sampled_from(["stages", "disparity", "method", "depth",
                                                                "voxel_size", "alpha", "z_range", "rectify",
                                                                "mode", "max_disparity", "x"]), children,
                                               max_size=4)),
    max_leaves=12)


@FUZZ
@given(doc=YAML_VALUES, raw=st.one_of(TOKENS, st.binary(max_size=120)))
def test_pipeline_config_loader(doc, raw: bytes) -> None:
    import yaml

    from stereopipe.pipeline import Pipeline

    texts = [yaml.safe_dump({"stages": doc}).encode(), yaml.safe_dump(doc).encode(), raw]
    for data in texts:
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "pipe.yaml"
            p.write_bytes(data)
            try:
                Pipeline.from_config(p)
            except StereopipeError:
                continue


@pytest.mark.parametrize("depth", [50, 10_000, 200_000])
def test_deeply_nested_config_is_one_error(tmp_path: Path, depth: int) -> None:
    from stereopipe.pipeline import Pipeline

    p = tmp_path / "deep.yaml"
    p.write_text("stages: " + "[" * depth + "]" * depth)
    with pytest.raises(StereopipeError):
        Pipeline.from_config(p)


def test_config_that_is_not_utf8(tmp_path: Path) -> None:
    from stereopipe.pipeline import Pipeline

    p = tmp_path / "latin1.yaml"
    p.write_bytes("stages: [rectify]  # caf\xe9\n".encode("latin-1"))
    with pytest.raises(StereopipeError, match="UTF-8"):
        Pipeline.from_config(p)
