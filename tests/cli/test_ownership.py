"""Output ownership (issue 22 item 2): "phshape wrote it" is a proof, publishing never replaces
what appeared after the start, and a dead run's temporary folder is cleaned up."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from typer.testing import CliRunner

from phshape.cli import app
from phshape.errors import InputError
from phshape.io.atomic import file_sha256
from phshape.io.outputs import (
    OWNER,
    OutputRaceError,
    atomic_dir,
    atomic_write_text,
    foreign_files,
    remove_stale,
    rename_noreplace,
)

ROOT = Path(__file__).resolve().parents[2]
CBHA = ROOT / "configs" / "cbha.toml"
runner = CliRunner()


def _simulate(out: Path, *extra: str):
    return runner.invoke(app, ["simulate", "-c", str(CBHA), "-o", str(out), "-n", "4", *extra])


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("own") / "sim"
    res = _simulate(out)
    assert res.exit_code == 0, res.output
    return out


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def _contents(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_the_manifest_lists_every_file_with_size_and_sha256(sim_run):
    data = json.loads((sim_run / "manifest.json").read_text())
    listed = {e["path"]: e for e in data["files"]}
    on_disk = {p.name for p in sim_run.iterdir()} - {"manifest.json"}
    assert set(listed) == on_disk
    for name, e in listed.items():
        assert e["size"] == (sim_run / name).stat().st_size
        assert e["sha256"] == file_sha256(sim_run / name)
    assert foreign_files(sim_run) == []


def test_overwrite_refuses_a_run_folder_with_user_files(sim_run, tmp_path):
    run = _copy(sim_run, tmp_path / "run")
    atomic_write_text(run / "my_notes.txt", "mine")
    (run / "my_plots").mkdir()
    atomic_write_text(run / "my_plots" / "a.txt", "mine too")
    before = _contents(run)
    res = _simulate(run, "--overwrite")
    assert res.exit_code == 3, res.output
    assert "my_notes.txt (not written by phshape)" in res.stderr
    assert "my_plots/a.txt (not written by phshape)" in res.stderr
    assert _contents(run) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_overwrite_refuses_an_empty_user_subfolder_a_changed_and_a_missing_file(sim_run,
                                                                              tmp_path):
    run = _copy(sim_run, tmp_path / "run")
    (run / "empty_dir").mkdir()
    assert foreign_files(run) == ["empty_dir/ (not written by phshape)"]
    (run / "empty_dir").rmdir()
    (run / "lengths.csv").write_text("edited by hand\n")
    assert foreign_files(run) == ["lengths.csv (changed since phshape wrote it)"]
    (run / "lengths.csv").unlink()
    assert foreign_files(run) == ["lengths.csv (in manifest.json, missing)"]
    res = _simulate(run, "--overwrite")
    assert res.exit_code == 3 and "lengths.csv (in manifest.json, missing)" in res.stderr


def test_a_manifest_copied_into_a_user_folder_proves_nothing(sim_run, tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "manifest.json").write_bytes((sim_run / "manifest.json").read_bytes())
    (mine / "thesis.tex").write_text("years of work")
    before = _contents(mine)
    res = _simulate(mine, "--overwrite")
    assert res.exit_code == 3, res.output
    assert "thesis.tex (not written by phshape)" in res.stderr
    assert "take.csv (in manifest.json, missing)" in res.stderr
    assert _contents(mine) == before
    # an old-style manifest (no file list) is not a proof either
    (mine / "manifest.json").write_text('{"phshape_version": "0.1.0"}')
    assert "thesis.tex (its manifest.json has no list of the files phshape wrote)" in \
        foreign_files(mine)


def test_overwrite_replaces_an_exact_run_and_deletes_only_its_files(sim_run, tmp_path):
    run = _copy(sim_run, tmp_path / "run")
    res = _simulate(run, "--overwrite", "--seed", "5")
    assert res.exit_code == 0, res.output
    assert foreign_files(run) == []
    assert _contents(run) != _contents(sim_run)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


@pytest.mark.parametrize("what", ["folder", "file"])
def test_a_folder_or_file_created_at_out_during_the_run_is_never_replaced(tmp_path, what):
    out = tmp_path / "out"
    with pytest.raises(OutputRaceError) as info, atomic_dir(out) as tmp:
        atomic_write_text(tmp / "result.txt", "phshape's")
        if what == "folder":
            out.mkdir()
            (out / "user.txt").write_text("user's")
        else:
            out.write_text("user's file")
    kept = info.value.kept
    assert str(kept) in str(info.value) and kept.name.startswith("out.unpublished-")
    assert (kept / "result.txt").read_text() == "phshape's"
    assert foreign_files(kept) == []            # the kept folder is a proper run folder
    if what == "folder":
        assert _contents(out) == {"user.txt": b"user's"}
    else:
        assert out.read_text() == "user's file"
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name or ".old-" in p.name]


def test_an_empty_folder_created_at_out_during_the_run_is_not_replaced(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(OutputRaceError), atomic_dir(out) as tmp:
        atomic_write_text(tmp / "result.txt", "x")
        out.mkdir()
    assert out.is_dir() and not any(out.iterdir())


def test_files_put_in_an_empty_out_during_the_run_are_kept(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(OutputRaceError), atomic_dir(out) as tmp:
        atomic_write_text(tmp / "result.txt", "x")
        (out / "user.txt").write_text("user's")
    assert (out / "user.txt").read_text() == "user's"


def test_a_file_added_to_the_old_run_during_an_overwrite_stops_the_publish(tmp_path):
    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        atomic_write_text(tmp / "result.txt", "first")
    with pytest.raises(OutputRaceError) as info, atomic_dir(out, overwrite=True) as tmp:
        atomic_write_text(tmp / "result.txt", "second")
        (out / "my_notes.txt").write_text("added meanwhile")
    assert "my_notes.txt (not written by phshape)" in str(info.value)
    assert (out / "result.txt").read_text() == "first"
    assert (out / "my_notes.txt").read_text() == "added meanwhile"
    assert (info.value.kept / "result.txt").read_text() == "second"
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name or ".old-" in p.name]


def test_rename_noreplace_never_replaces_an_empty_folder(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x").write_text("1")
    (tmp_path / "b").mkdir()
    assert rename_noreplace(tmp_path / "a", tmp_path / "b") is False
    assert (tmp_path / "a" / "x").exists() and not any((tmp_path / "b").iterdir())
    assert rename_noreplace(tmp_path / "a", tmp_path / "c") is True
    assert (tmp_path / "c" / "x").read_text() == "1"


RACER = textwrap.dedent("""
    import glob, os, sys, time
    from phshape.io.outputs import OutputRaceError, atomic_dir, atomic_write_text
    out, tag = sys.argv[1], sys.argv[2]
    try:
        with atomic_dir(out) as tmp:
            atomic_write_text(tmp / "result.txt", tag)
            deadline = time.monotonic() + 20
            # both runs have started (checked --out) before either publishes
            while len(glob.glob(os.path.join(os.path.dirname(out), ".out.tmp-*"))) < 2:
                if time.monotonic() > deadline:
                    sys.exit(5)
                time.sleep(0.02)
            time.sleep(0.2)
    except OutputRaceError as exc:
        print(exc, file=sys.stderr)
        sys.exit(3)
""")


def test_two_runs_started_together_on_the_same_new_out(tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    procs = [subprocess.Popen([sys.executable, "-c", RACER, str(out), tag], env=env,
                              stderr=subprocess.PIPE, text=True) for tag in ("A", "B")]
    codes, errs = [], []
    for p in procs:
        _, err = p.communicate(timeout=60)
        codes.append(p.returncode)
        errs.append(err)
    assert sorted(codes) == [0, 3], (codes, errs)
    winner = "AB"[codes.index(0)]
    loser = "AB"[codes.index(3)]
    assert (out / "result.txt").read_text() == winner
    kept = [p for p in tmp_path.iterdir() if p.name.startswith("out.unpublished-")]
    assert len(kept) == 1 and (kept[0] / "result.txt").read_text() == loser
    assert str(kept[0]) in errs[codes.index(3)]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["out", kept[0].name])


@pytest.mark.slow
def test_two_cli_runs_started_together_one_wins_nothing_is_lost(tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "phshape", "simulate", "-c", str(CBHA), "-o", str(out), "-n", "4"]
    procs = [subprocess.Popen(cmd + ["--seed", s], env=env, stderr=subprocess.PIPE, text=True,
                              stdout=subprocess.DEVNULL) for s in ("1", "2")]
    errs = [p.communicate(timeout=120)[1] for p in procs]
    codes = [p.returncode for p in procs]
    assert sorted(codes) == [0, 3], errs
    assert foreign_files(out) == []
    kept = [p for p in tmp_path.iterdir() if p.name != "out"]
    assert all(p.name.startswith("out.unpublished-") for p in kept)   # or refused at the start


SLEEPER = textwrap.dedent("""
    import sys, time
    from phshape.io.outputs import atomic_dir, atomic_write_text
    with atomic_dir(sys.argv[1]) as tmp:
        atomic_write_text(tmp / "half.txt", "half written")
        print(tmp, flush=True)
        time.sleep(60)
""")


def test_a_sigkilled_runs_temporary_folder_is_removed_by_the_next_run(tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    dead = subprocess.Popen([sys.executable, "-c", SLEEPER, str(out)], env=env,
                            stdout=subprocess.PIPE, text=True)
    live = subprocess.Popen([sys.executable, "-c", SLEEPER, str(out)], env=env,
                            stdout=subprocess.PIPE, text=True)
    try:
        dead_tmp = Path(dead.stdout.readline().strip())
        live_tmp = Path(live.stdout.readline().strip())
        dead.send_signal(signal.SIGKILL)
        dead.wait(timeout=10)
        assert dead_tmp.is_dir() and (dead_tmp / OWNER).exists()
        # another host's temporary folder is never judged from here
        other = tmp_path / ".out.tmp-otherhost"
        other.mkdir()
        (other / OWNER).write_text(json.dumps({"host": "elsewhere", "pid": dead.pid}))
        with atomic_dir(out) as tmp:
            atomic_write_text(tmp / "result.txt", "done")
        assert not dead_tmp.exists()
        assert live_tmp.is_dir() and (live_tmp / "half.txt").exists()
        assert other.is_dir()
        assert (out / "result.txt").read_text() == "done"
    finally:
        live.kill()
        live.wait(timeout=10)
        dead.stdout.close()
        live.stdout.close()


def test_a_reused_pid_does_not_keep_a_stale_folder(tmp_path):
    stale = tmp_path / ".out.tmp-abc"
    stale.mkdir()
    import socket

    # our own PID, but another process start time: the run that wrote it is gone
    (stale / OWNER).write_text(json.dumps({"host": socket.gethostname(), "pid": os.getpid(),
                                           "start": "-1"}))
    if not Path(f"/proc/{os.getpid()}/stat").exists():
        pytest.skip("no /proc: process start times are not available on this system")
    assert remove_stale(tmp_path, "out") == [stale]


def test_an_error_inside_the_run_keeps_nothing_and_the_old_run(tmp_path):
    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        atomic_write_text(tmp / "result.txt", "first")
    with pytest.raises(InputError, match="boom"), atomic_dir(out, overwrite=True) as tmp:
        atomic_write_text(tmp / "result.txt", "second")
        raise InputError("boom")
    assert (out / "result.txt").read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_an_earlier_run_moved_aside_by_a_killed_overwrite_is_put_back(tmp_path):
    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        atomic_write_text(tmp / "result.txt", "first")
    # the state a run killed between "move aside" and "publish" leaves behind
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    import socket

    stale = tmp_path / ".out.tmp-abcd1234"
    stale.mkdir()
    (stale / OWNER).write_text(json.dumps({"host": socket.gethostname(),
                                           "pid": int(dead.stdout), "start": None}))
    os.rename(out, tmp_path / ".out.old-abcd1234")
    assert remove_stale(tmp_path, "out") == [stale]
    assert (out / "result.txt").read_text() == "first" and foreign_files(out) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
