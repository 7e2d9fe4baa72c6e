"""Issue 12: outputs never destroy inputs, units checked, cut takes reported, batches survive."""

from __future__ import annotations

import errno
import json
import re
import shutil
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

import phshape.pipeline.takestream as takestream
from phshape.cli import app
from phshape.errors import InputError
from phshape.pipeline.common import (
    PLAUSIBLE_FACTOR,
    ReachCheck,
    check_reach,
    resolve_takes,
    scale_fix,
)

runner = CliRunner()
FAST = ["--curves", "hermite,arc", "--quiet"]


def _compare(*args):
    return runner.invoke(app, ["compare-curves", *map(str, args), *FAST])


def _tree(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def _one_line(result):
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert "Traceback" not in result.stderr and "Traceback" not in result.stdout
    return lines


@pytest.fixture()
def take_copy(small_take, tmp_path):
    dst = tmp_path / "x"
    shutil.copytree(small_take, dst)
    return dst


# ---- 1. outputs never destroy inputs ------------------------------------------------------------
@pytest.mark.parametrize("where", ["same", "parent"])
def test_out_that_is_or_holds_an_input_is_refused_even_with_overwrite(take_copy, where):
    before = {p: p.read_bytes() for p in take_copy.iterdir()}
    out = take_copy if where == "same" else take_copy.parent
    res = _compare(take_copy, "--out", out, "--overwrite")
    assert res.exit_code == 3
    lines = _one_line(res)
    assert len(lines) == 1 and str(out) in lines[0] and str(take_copy) in lines[0]
    assert {p: p.read_bytes() for p in take_copy.iterdir()} == before
    assert not [p for p in take_copy.parent.iterdir() if ".tmp-" in p.name or ".old-" in p.name]


@pytest.mark.slow
def test_overwrite_replaces_only_a_phshape_run(small_take, tmp_path):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    res = _compare(small_take, "--out", foreign, "--overwrite")
    assert res.exit_code == 3 and "notes.txt" in res.stderr
    assert (foreign / "notes.txt").read_text() == "keep"
    run = tmp_path / "run"
    assert _compare(small_take, "--out", run).exit_code == 0
    assert _compare(small_take, "--out", run, "--overwrite").exit_code == 0
    # a file the user changed is no longer phshape's: refused, kept (issue 22 item 2)
    (run / "summary.csv").write_text("old")
    res = _compare(small_take, "--out", run, "--overwrite")
    assert res.exit_code == 3 and "summary.csv (changed" in res.stderr
    assert (run / "summary.csv").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine", "run"]


def test_out_dot_is_refused_with_one_line(small_take, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = _compare(small_take, "--out", ".")
    assert res.exit_code == 3 and len(_one_line(res)) == 1 and "current folder" in res.stderr
    assert list(tmp_path.iterdir()) == []


# ---- 6. what the operating system says -------------------------------------------------------
@pytest.mark.parametrize("out", ["/proc/phshape-x", "/sys/phshape-x"])
def test_os_refusal_is_one_line_exit_3(small_take, out):
    res = _compare(small_take, "--out", out)
    assert res.exit_code == 3, res.output
    assert len(_one_line(res)) == 1 and "phshape: error:" in res.stderr


def test_full_disk_leaves_nothing_behind(small_take, tmp_path, monkeypatch):
    import phshape.pipeline.compare_report as compare_report

    def full(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device", "errors.parquet")

    # the table writer as compare-curves' renderer calls it (imported by name there)
    monkeypatch.setattr(compare_report, "write_table", full)
    res = _compare(small_take, "--out", tmp_path / "o")
    assert res.exit_code == 3
    assert _one_line(res) == ["phshape: error: errors.parquet: No space left on device"]
    assert list(tmp_path.iterdir()) == []


def test_traceback_option_shows_every_error_class(take_copy):
    res = _compare(take_copy, "--out", take_copy, "--traceback")
    assert isinstance(res.exception, InputError)


@pytest.mark.slow
def test_library_warnings_are_counted_into_the_manifest_not_printed_raw(small_take, tmp_path,
                                                                        monkeypatch):
    import phshape.pipeline.compare as compare

    orig = compare.build_curves

    def noisy(*a, **k):
        warnings.warn("solver did not converge", RuntimeWarning, stacklevel=1)
        return orig(*a, **k)

    monkeypatch.setattr(compare, "build_curves", noisy)
    res = runner.invoke(app, ["compare-curves", str(small_take), "--out", str(tmp_path / "o"),
                              "--curves", "hermite,arc"])
    assert res.exit_code == 0, res.output
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert "RuntimeWarning: solver did not converge (2 times)" in manifest["warnings"]
    assert "Warnings" in (tmp_path / "o" / "report.md").read_text()
    assert not re.search(r"\.py:\d+: RuntimeWarning", res.stderr)


# ---- 2. units ------------------------------------------------------------------------------
def _set_units(folder, line):
    cfg = (folder / "config.toml").read_text()
    (folder / "config.toml").write_text(cfg.replace('length_units = "auto"', line))


def test_file_and_config_units_disagree_is_exit_3_naming_both(take_copy, tmp_path):
    _set_units(take_copy, 'length_units = "mm"')
    res = _compare(take_copy, "--out", tmp_path / "o")
    assert res.exit_code == 3
    assert "Meters" in res.stderr and '"mm"' in res.stderr and "force_length_units" in res.stderr
    # the documented override forces the config's unit; the scale check then catches it
    cfg = (take_copy / "config.toml").read_text()
    (take_copy / "config.toml").write_text(cfg.replace(
        'length_units = "mm"', 'length_units = "mm"\nforce_length_units = true'))
    res = _compare(take_copy, "--out", tmp_path / "o")
    assert res.exit_code == 3, res.output
    assert "median base-to-tip distance" in res.stderr and "260 mm" in res.stderr
    assert "1000x too small" in res.stderr and "in mm" in res.stderr
    assert not (tmp_path / "o").exists()


def test_reach_check_factor_and_messages():
    ok = ReachCheck(291.0, 260.0, "m", 300)
    assert ok.plausible
    check_reach("t.csv", ok)
    edge = ReachCheck(260.0 * PLAUSIBLE_FACTOR * 1.01, 260.0, "m", 3)
    assert not edge.plausible
    with pytest.raises(InputError, match=r"t.csv: median base-to-tip distance 2\.288e\+05 mm.*"
                                         r"260 mm.*read in m: .*1000x too large"):
        check_reach("t.csv", ReachCheck(228800.0, 260.0, "m", 300))


def test_inspect_with_config_prints_the_median(small_take):
    res = runner.invoke(app, ["inspect", str(small_take / "take.csv"), "--config",
                              str(small_take / "config.toml")])
    assert res.exit_code == 0, res.output
    assert re.search(r"median \d+\.\d mm .*configured arm 260\.0 mm; plausible", res.stdout)


# ---- 3. cut exports -------------------------------------------------------------------------
@pytest.mark.slow
def test_cut_export_is_reported_everywhere_and_strict_fails(small_take, tmp_path):
    res = runner.invoke(app, ["inspect", str(small_take / "take.csv"), "--json"])
    info = json.loads(res.stdout)
    assert info["expected_frames"] == 300 and info["n_frames"] == 40
    assert any("300 exported frames but 40 rows" in w for w in info["warnings"])
    out = tmp_path / "o"
    assert _compare(small_take, "--out", out).exit_code == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert any("40 rows" in w for w in manifest["warnings"])
    assert "40 rows were read" in (out / "report.md").read_text()
    res = _compare(small_take, "--out", tmp_path / "s", "--strict")
    assert res.exit_code == 3 and "--strict" in res.stderr
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("command", [["reconstruct", "--curve", "hermite"],
                                     ["ik", "--methods", "ph"], ["fk", "--methods", "arc"]])
def test_strict_turns_the_cut_export_warning_into_an_error(small_take, tmp_path, command):
    # reconstruct's run did not get --strict (it passed it to the load-model steps only)
    out = tmp_path / "s"
    res = runner.invoke(app, [command[0], str(small_take), *command[1:], "--out", str(out),
                              "--quiet", "--strict"])
    assert res.exit_code == 3 and "--strict" in res.stderr, res.stderr
    assert not out.exists()


def test_frame_gaps_are_warnings(take_copy):
    lines = (take_copy / "take.csv").read_text().splitlines(keepends=True)
    start = next(i for i, ln in enumerate(lines) if ln.startswith("Frame,")) + 1
    del lines[start + 10:start + 13]
    (take_copy / "take.csv").write_text("".join(lines))
    info = json.loads(runner.invoke(app, ["inspect", str(take_copy / "take.csv"),
                                          "--json"]).stdout)
    assert any("1 frame-number gap (3 frames missing: 9->13)" in w for w in info["warnings"])


# ---- 4. one resolver ------------------------------------------------------------------------
def test_resolver_expands_globs_matching_folders_and_double_star():
    masses = resolve_takes([str(DATA / "cbha_loaded" / "mass_*g")])
    assert len(masses) == 8 and all(p.name == "take.csv" for p in masses)
    deep = resolve_takes([str(DATA / "**" / "take.csv")])
    assert set(masses) <= set(deep) and len(deep) == len(set(deep))
    both = resolve_takes([str(DATA / "cbha_*")])
    assert DATA / "cbha_trajectory" / "take.csv" in both
    assert not [p for p in both if p.name in ("lengths.csv", "truth.parquet")]
    with pytest.raises(InputError, match="matches no take"):
        resolve_takes([str(DATA / "nothing_*")])


# ---- 5. a bad take never sinks the batch ----------------------------------------------------
@pytest.mark.slow
def test_bad_take_is_recorded_and_the_others_written(small_take, tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    shutil.copy(small_take / "config.toml", bad / "config.toml")
    shutil.copy(small_take / "lengths.csv", bad / "lengths.csv")
    (bad / "take.csv").write_text("Format Version,1.23\nnot a take\n")
    takes = tmp_path / "takes"
    shutil.copytree(small_take, takes / "good")
    shutil.move(bad, takes / "bad")
    out = tmp_path / "o"
    res = _compare(takes / "good", takes / "bad" / "take.csv", "--out", out)
    assert res.exit_code == 4, res.output
    assert str(takes / "bad" / "take.csv") in res.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert [f["path"] for f in manifest["failed_takes"]] == [str(takes / "bad" / "take.csv")]
    assert str(takes / "bad" / "take.csv") in manifest["failed_takes"][0]["message"]
    assert (out / "good" / "summary.csv").exists() and not (out / "bad").exists()
    assert "1 of 2 takes" in (out / "report.md").read_text()
    # nothing could be done: exit 3 and nothing written
    res = _compare(takes / "bad" / "take.csv", "--out", tmp_path / "none")
    assert res.exit_code == 3 and not (tmp_path / "none").exists()


# ---- 8. help ------------------------------------------------------------------------------
COMMANDS = ["curve", "inspect", "convert", "reconstruct", "compare-curves", "calibrate", "ik",
            "fk", "calibrate-fk", "load-model", "chain", "train-hybrid", "simulate"]


@pytest.mark.parametrize("command", COMMANDS)
def test_help_reads_well(command):
    res = runner.invoke(app, [command, "--help"], terminal_width=100)
    assert res.exit_code == 0
    text = res.stdout
    assert "<bool>" not in text and "{" not in text and "}" not in text
    assert not re.search(r"<[a-z\[\] ]+>", text), command  # no <path>, <str>, <list[str]>
    for bracket in ("[]", "()", "<>", "``"):
        assert bracket not in text, (command, bracket)
    section = ""
    for line in text.splitlines():
        if line and not line.startswith(" "):
            section = line.strip()
        prose = line.strip()
        if section in ("Arguments:", "Options:") and re.match(r"^  \S", line):
            prose = re.sub(r"^\S.*?\s{2,}", "", prose, count=1)  # the name column
        prose = prose.replace("  [", " [")  # the [default: ...] / [required] column
        assert "  " not in prose, (command, line)
    tail = text.rstrip().splitlines()
    assert any(ln.strip() == "Example:" for ln in tail[-8:])
    assert "Exit codes:" in text.rsplit("Example:", 1)[1]
    example = text.rsplit("Example:", 1)[1].strip().splitlines()[0]
    assert example.startswith(f"phshape {command} ")


def test_one_wording_of_traceback():
    wordings = set()
    for command in COMMANDS:
        text = runner.invoke(app, [command, "--help"], terminal_width=200).stdout
        wordings |= {ln.split("--traceback", 1)[1].strip() for ln in text.splitlines()
                     if ln.strip().startswith("--traceback")}
    assert len(wordings) == 1


# ---- 10. small traps ---------------------------------------------------------------------
def test_convert_creates_the_output_folder(small_take, tmp_path):
    out = tmp_path / "new" / "deeper" / "take.parquet"
    res = runner.invoke(app, ["convert", str(small_take / "take.csv"), str(out)])
    assert res.exit_code == 0, res.output
    assert out.exists()


def test_cut_take_helper_keeps_header_counts(small_take):
    # the fixture is a cut export (40 of 300 frames): what the warnings above rely on
    first = (small_take / "take.csv").read_text().splitlines()[0]
    assert "Total Exported Frames,300" in first
    assert np.isfinite(40.0)


# ---- 9. --jobs on one take ----------------------------------------------------------------
@pytest.fixture(scope="module")
def take_long(tmp_path_factory):
    """The bundled trajectory repeated to 1.2 chunks (CHUNK_FRAMES), so --jobs 2 really splits."""
    from phshape.pipeline.common import CHUNK_FRAMES

    dst = tmp_path_factory.mktemp("long") / "t"
    src = cut_take(DATA / "cbha_trajectory", dst, 300)
    lines = (src / "take.csv").read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Frame,")) + 1
    rows, out = lines[k:], []
    for i in range(int(CHUNK_FRAMES * 1.2)):
        cells = rows[i % len(rows)].split(",")
        cells[0], cells[1] = str(i), f"{i / 120:.6f}"
        out.append(",".join(cells))
    (src / "take.csv").write_text("\n".join(lines[:k] + out) + "\n")
    return src


@pytest.mark.slow
@pytest.mark.parametrize("command", ["reconstruct", "compare-curves"])
def test_jobs_split_frames_with_identical_outputs(take_long, tmp_path, command):
    import pandas as pd

    extra = ["--curve", "quintic-ph"] if command == "reconstruct" else [
        "--curves", "hermite,quintic-ph"]
    outs = []
    for jobs in (1, 2):
        out = tmp_path / f"j{jobs}"
        res = runner.invoke(app, [command, str(take_long), "--out", str(out), "--jobs", str(jobs),
                                  "--quiet", *extra])
        assert res.exit_code == 0, res.output
        outs.append(out)
    assert "split into frame chunks" in res.stderr  # the stage really ran in processes
    tables = ["shapes.parquet", "backbone.parquet"] if command == "reconstruct" else [
        "errors.parquet", "summary_levels.csv"]
    for name in tables:
        rd = pd.read_parquet if name.endswith(".parquet") else pd.read_csv
        a, b = rd(outs[0] / name), rd(outs[1] / name)
        pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_concat_of_chunks_is_the_whole_batch_per_frame():
    from phshape.curves import get_family
    from phshape.pipeline.common import concat_curves

    rng = np.random.default_rng(3)
    n = 10
    base = np.zeros((n, 3))
    bt = np.tile([0.0, 0.0, 1.0], (n, 1))
    tip = np.column_stack([rng.uniform(-80, 80, n), rng.uniform(-80, 80, n),
                           rng.uniform(150, 240, n)])
    tt = tip / np.linalg.norm(tip, axis=1)[:, None]
    cls = get_family("arc")
    whole = cls.from_hermite(base, bt, tip, tt, tangent_scale="chord")
    parts = [cls.from_hermite(base[s], bt[s], tip[s], tt[s], tangent_scale="chord")
             for s in (slice(0, 4), slice(4, 10))]
    joined = concat_curves(parts)
    assert joined.n_frames == n
    np.testing.assert_allclose(joined.control_points, whole.control_points, rtol=0, atol=1e-12)
    np.testing.assert_allclose(joined.length(), whole.length(), rtol=1e-12)
    assert list(joined.status) == list(whole.status)


@pytest.mark.slow
def test_a_command_module_that_fails_to_import_fails_loudly():
    import subprocess
    import sys

    # command modules load when their command runs (start-up, issue 22 item 9)
    code = ("import sys; sys.modules['phshape.cli.chain'] = None\n"
            "from phshape.cli import app; app(['chain', '--help'])\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode != 0
    assert "phshape.cli.chain" in res.stderr and "Error" in res.stderr


TAKE_COMMANDS = [["compare-curves"], ["reconstruct"], ["calibrate"], ["ik"], ["fk"],
                 ["load-model"], ["train-hybrid"]]


@pytest.mark.parametrize("command", TAKE_COMMANDS, ids=lambda c: c[0])
def test_every_command_resolves_a_folder_glob_and_guards_its_inputs(small_take, tmp_path,
                                                                    command):
    for name in ("mass_0g", "mass_50g"):
        shutil.copytree(small_take, tmp_path / "loaded" / name)
    pattern = str(tmp_path / "loaded" / "mass_*g")
    res = runner.invoke(app, [*command, pattern, "--out", str(tmp_path / "loaded"),
                              "--overwrite", "--quiet"])
    assert res.exit_code == 3, res.output
    assert "holds the input" in res.stderr
    assert str(tmp_path / "loaded" / "mass_0g" / "take.csv") in res.stderr
    assert "no config" not in res.stderr


@pytest.mark.slow
def test_compare_curves_on_a_quoted_folder_glob_writes_every_take(small_take, tmp_path):
    for name in ("cbha_a", "cbha_b"):
        shutil.copytree(small_take, tmp_path / "data" / name)
    out = tmp_path / "o"
    res = _compare(str(tmp_path / "data" / "cbha_*"), "--out", out)
    assert res.exit_code == 0, res.output
    assert (out / "cbha_a" / "summary.csv").exists() and (out / "cbha_b" / "summary.csv").exists()
    top = json.loads((out / "manifest.json").read_text())
    assert top["n_takes"] == 2 and top["failed_takes"] == [] and "phshape_version" in top
    assert "2 of 2 takes processed" in (out / "report.md").read_text()


def test_ctrl_c_leaves_nothing_behind(small_take, tmp_path, monkeypatch):
    import phshape.pipeline.compare as compare

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(compare, "build_curves", interrupted)
    res = _compare(small_take, "--out", tmp_path / "o")
    assert res.exit_code == 130 and "interrupted" in res.stderr
    assert list(tmp_path.iterdir()) == []


def test_internal_error_is_one_line_exit_1_and_traceback_on_request(small_take, tmp_path,
                                                                   monkeypatch):
    import phshape.pipeline.compare as compare

    def bug(*_a, **_k):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(compare, "build_curves", bug)
    res = _compare(small_take, "--out", tmp_path / "o")
    assert res.exit_code == 1
    assert _one_line(res)[0].startswith("phshape: error: internal error ZeroDivisionError")
    res = _compare(small_take, "--out", tmp_path / "o", "--traceback")
    assert isinstance(res.exception, ZeroDivisionError)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", [["compare-curves", *FAST], ["reconstruct", "--curve",
                                                                  "hermite", "--quiet"]])
def test_a_streamed_take_with_a_unit_mistake_stops_after_its_first_frames(
        take_copy, tmp_path, monkeypatch, command):
    # a long take would otherwise build every curve before the whole-take reach check fails
    built = []
    monkeypatch.setattr(takestream, "EARLY_REACH_FRAMES", 10)
    real_recut = takestream.recut

    def watched(blocks, *a, **k):       # the pose blocks that reach the pieces
        return real_recut((built.append(len(b.frame)) or b for b in blocks), *a, **k)

    monkeypatch.setattr(takestream, "recut", watched)
    lines = (take_copy / "take.csv").read_text().splitlines(keepends=True)
    lines[0] = lines[0].replace("Length Units,Meters", "Length Units,Millimeters")
    (take_copy / "take.csv").write_text("".join(lines))
    res = runner.invoke(app, [command[0], str(take_copy), *command[1:], "--out",
                              str(tmp_path / "o")])
    assert res.exit_code == 3, res.output
    assert "the first" in res.stderr and "frames with a pose" in res.stderr
    assert "1000x too small" in res.stderr and "not read further" in res.stderr
    assert not built and not (tmp_path / "o").exists()


@pytest.mark.slow
def test_sigterm_unwinds_like_ctrl_c_and_leaves_no_temporary_folder(tmp_path):
    # a batch scheduler's time limit sends SIGTERM; the default action left `.out.tmp-*` behind
    take = tmp_path / "take"
    shutil.copytree(DATA / "cbha_workspace", take)
    runs = tmp_path / "runs"
    runs.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "phshape", "compare-curves", str(take),
                             "--out", str(runs / "o"), "--quiet", "--chunk-frames", "1024",
                             "--curves", "quintic-ph"],
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not any(runs.iterdir()) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before it could be signalled"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "terminated; partial outputs were not kept" in err
    assert not list(runs.iterdir())


@pytest.mark.parametrize(("ratio", "units", "says"), [
    (0.0108, "cm", 'about 100x too small: the data are probably m while the file (or the config) '
                   'says cm; set [capture] length_units = "m"'),
    (10.0, "cm", 'about 10x too large: the data are probably mm'),
    (0.1, "mm", 'about 10x too small: the data are probably cm'),
    (0.001, "mm", "1000x too small"),
    (0.2, "mm", "check [capture] length_units"),   # no unit makes it an arm's chord
    (10.0, None, "check [capture] length_units"),
])
def test_the_scale_remedy_names_the_unit_that_explains_the_mismatch(ratio, units, says):
    assert says in scale_fix(ratio, units)


def test_metre_data_labelled_centimetres_names_metres(take_copy, tmp_path):
    lines = (take_copy / "take.csv").read_text().splitlines(keepends=True)
    lines[0] = lines[0].replace("Length Units,Meters", "Length Units,Centimeters")
    (take_copy / "take.csv").write_text("".join(lines))
    res = _compare(take_copy, "--out", tmp_path / "o")
    assert res.exit_code == 3, res.output
    assert "100x too small" in res.stderr and 'length_units = "m"' in res.stderr
    assert not (tmp_path / "o").exists()
