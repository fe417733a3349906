"""All-or-nothing output folders: commit, rollback, lock, mount points, disk full, signals at every step."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from stereopipe.errors import OutputError
from stereopipe.output_dir import META, check_output_dir, output_transaction

WRITER = textwrap.dedent("""
    import sys
    from stereopipe.output_dir import output_transaction
    out, tag, names = sys.argv[1], sys.argv[2], sys.argv[3].split(",")
    with output_transaction(out) as staging:
        for n in names:
            (staging / n).write_text(tag)
""")


def visible(out: Path) -> dict[str, str]:
    """What a reader of ``out`` sees: the outputs that resolve to a file, and their contents."""
    return {p.name: p.read_text() for p in sorted(out.iterdir()) if p.name != META and p.is_file()}


def write(out: Path, tag: str, names: str) -> None:
    with output_transaction(out) as staging:
        for n in names.split(","):
            (staging / n).write_text(tag)


def test_rerun_replaces_the_whole_set(tmp_path: Path) -> None:
    out = tmp_path / "out"
    write(out, "1", "a,b,mesh.ply")
    assert visible(out) == {"a": "1", "b": "1", "mesh.ply": "1"}
    write(out, "2", "a,b")
    assert visible(out) == {"a": "2", "b": "2"}  # no stale mesh.ply beside the new outputs
    assert not (out / "mesh.ply").is_symlink()
    assert len(list((out / META / "runs").iterdir())) == 1


def test_error_while_writing_keeps_the_previous_run(tmp_path: Path) -> None:
    out = tmp_path / "out"
    write(out, "1", "a,b")
    with pytest.raises(RuntimeError):
        with output_transaction(out) as staging:
            (staging / "a").write_text("2")
            raise RuntimeError("the pipeline failed")
    assert visible(out) == {"a": "1", "b": "1"}
    assert len(list((out / META / "runs").iterdir())) == 1


def test_folders_and_foreign_files(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with output_transaction(out) as staging:
        (staging / "a").write_text("2")
        (staging / "frame1").mkdir()
        (staging / "frame1" / "x").write_text("2")
    assert visible(out) == {"a": "2", "notes.txt": "mine"}
    assert (out / "frame1" / "x").read_text() == "2"


def _tree(out: Path) -> dict[str, str]:
    """Every entry under ``out`` (links by target, files by content), to tell that nothing changed."""
    entries = {}
    for p in sorted(out.rglob("*")):
        key = str(p.relative_to(out))
        if p.is_symlink():
            entries[key] = "-> " + os.readlink(p)
        elif p.is_file():
            entries[key] = p.read_text()
        else:
            entries[key] = "/"
    return entries


def _foreign(out: Path, kind: str) -> None:
    """A user's item under the output name ``a``."""
    a = out / "a"
    if kind == "file":  # also what a stereopipe before the linked layout wrote: cannot be told apart
        a.write_text("precious")
    elif kind == "folder":
        (a / "sub").mkdir(parents=True)
        (a / "sub" / "data.txt").write_text("precious")
    elif kind == "link":
        (out / "elsewhere.txt").write_text("precious")
        a.symlink_to("elsewhere.txt")
    elif kind == "dangling link":
        a.symlink_to("nowhere")
    elif kind == "link into a run":  # not the layout's own link for this name
        a.symlink_to(os.path.join(META, "current", "b"))


@pytest.mark.parametrize("kind", ["file", "folder", "link", "dangling link", "link into a run"])
@pytest.mark.parametrize("previous", [False, True])
def test_a_foreign_item_with_an_output_name_is_refused_and_kept(tmp_path: Path, kind: str,
                                                                previous: bool) -> None:
    out = tmp_path / "out"
    out.mkdir()
    if previous:
        write(out, "1", "b")
    _foreign(out, kind)
    before = _tree(out)
    body = []
    with pytest.raises(OutputError) as err:
        with output_transaction(out) as staging:
            body.append(1)
            for n in ("a", "b"):
                (staging / n).write_text("2")
    assert str(err.value) == (f"{out / 'a'} exists and was not written by stereopipe; move it away or "
                              "choose another output folder")
    assert body  # (found at the commit: the caller did not say which names it writes)
    assert _tree(out) == before  # nothing moved, deleted or added; no .stereopipe left in a fresh folder
    assert (META in before) == previous


def test_every_foreign_name_is_listed_and_names_are_checked_first(tmp_path: Path) -> None:
    from stereopipe.output_dir import OutputTransaction

    out = tmp_path / "out"
    out.mkdir()
    for n in ("a", "b"):
        (out / n).write_text("mine")
    before = _tree(out)
    with pytest.raises(OutputError, match=rf"^{out / 'a'}, {out / 'b'} exist and were not written by "
                                          "stereopipe; move them away"):
        with OutputTransaction(out, names=("a", "b", "c")):
            raise AssertionError("the run must not start")
    assert _tree(out) == before


def test_own_links_are_replaced_and_foreign_files_beside_them_kept(tmp_path: Path) -> None:
    out = tmp_path / "out"
    write(out, "1", "a,b")
    (out / "notes.txt").write_text("mine")
    with output_transaction(out) as staging:  # dangling own links (names the last run did not write) too
        (staging / "a").write_text("2")
    assert visible(out) == {"a": "2", "notes.txt": "mine"}
    write(out, "3", "a,b")
    assert visible(out) == {"a": "3", "b": "3", "notes.txt": "mine"}


def test_a_foreign_item_appearing_during_the_commit_is_kept(tmp_path: Path, monkeypatch) -> None:
    from stereopipe.output_dir import OutputTransaction

    out = tmp_path / "out"
    write(out, "1", "z")
    checks = []
    original = OutputTransaction.refuse_foreign

    def late(self, names):  # the commit's check passes, then a user's file appears
        names = list(names)
        checks.append(names)
        if len(checks) == 2:
            (out / "m").write_text("precious")
            return None
        return original(self, names)

    monkeypatch.setattr(OutputTransaction, "refuse_foreign", late)
    with pytest.raises(OutputError, match="m exists and was not written by stereopipe"):
        with output_transaction(out) as staging:
            for n in ("a", "m", "z"):
                (staging / n).write_text("2")
    assert (out / "m").read_text() == "precious"
    assert not (out / "a").is_symlink()  # the links made before it were taken back
    assert visible(out) == {"z": "1", "m": "precious"}


def test_second_writer_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with output_transaction(out):
        with pytest.raises(OutputError, match=r"another stereopipe process \(pid \d+\)"):
            with output_transaction(out):
                pass
    write(out, "1", "a")  # the lock is released afterwards


def test_output_path_problems_are_found_first(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputError, match="exists and is not a folder"):
        check_output_dir(f)
    with pytest.raises(OutputError, match="not a folder"):
        check_output_dir(f / "sub")
    fresh = tmp_path / "new" / "out"
    with pytest.raises(RuntimeError):
        with output_transaction(fresh):
            raise RuntimeError("failed before anything was committed")
    assert not fresh.exists()  # a failed first run leaves no trace
    if os.getuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(OutputError, match="not writable"):
            check_output_dir(ro)


def test_output_folder_that_is_a_mount_point(tmpfs) -> None:
    out = tmpfs("4m")
    write(out, "1", "a,b")
    write(out, "2", "a")
    assert visible(out) == {"a": "2"}


def test_disk_full_names_the_output_folder_and_keeps_the_old_run(tmpfs) -> None:
    out = tmpfs("256k")
    write(out, "1", "a,b")
    with pytest.raises(OutputError) as err:
        with output_transaction(out) as staging:
            (staging / "a").write_bytes(b"\0" * (1 << 20))
    msg = str(err.value)
    assert msg.startswith(f"{out}:") and "no space left" in msg and META not in msg
    assert visible(out) == {"a": "1", "b": "1"}


# -- signals injected at every step of a commit -------------------------------------------------------
STEPS = ("rename", "symlink", "unlink", "unlinkat", "mkdir", "rmdir", "fsync", "flock")


def _count(trace: Path) -> dict[str, int]:
    counts = {}
    for line in trace.read_text().splitlines():
        for s in STEPS:
            if line.split("(")[0].split()[-1] == s:
                counts[s] = counts.get(s, 0) + 1
    return counts


@pytest.mark.skipif(shutil.which("strace") is None, reason="strace (Debian package) is not installed")
def test_signal_at_every_step_leaves_old_or_new(tmp_path: Path) -> None:
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    old, new = {"a": "1", "b": "1", "c": "1"}, {"a": "2", "b": "2", "d": "2"}

    def fresh() -> Path:
        out = tmp_path / "out"
        shutil.rmtree(out, ignore_errors=True)
        subprocess.run([sys.executable, str(script), str(out), "1", "a,b,c"], check=True, env=env)
        return out

    out = fresh()
    trace = tmp_path / "trace.txt"
    subprocess.run(["strace", "-f", "-o", str(trace), "-e", "trace=" + ",".join(STEPS), sys.executable,
                    str(script), str(out), "2", "a,b,d"], check=True, env=env, capture_output=True)
    counts = _count(trace)
    assert counts.get("rename", 0) >= 1 and counts.get("symlink", 0) >= 1, counts
    injected = 0
    for sig in ("SIGKILL", "SIGTERM", "SIGINT"):
        for step, n in counts.items():
            for when in range(1, n + 1):
                out = fresh()
                r = subprocess.run(["strace", "-f", "-o", "/dev/null", "-e", f"trace={step}", "-e",
                                    f"inject={step}:signal={sig}:when={when}", sys.executable, str(script),
                                    str(out), "2", "a,b,d"], env=env, capture_output=True)
                seen = visible(out)
                assert seen in (old, new), (sig, step, when, seen, r.returncode)
                if seen == old:
                    injected += 1
                    assert r.returncode != 0
                # the next run cleans up what the killed one left and commits normally
                write(out, "3", "a")
                assert visible(out) == {"a": "3"}
                assert len(list((out / META / "runs").iterdir())) == 1
                assert sorted(p.name for p in out.iterdir()) == [META, "a"]
    assert injected > 0
    assert signal.SIGKILL  # (the names above are strace's)
