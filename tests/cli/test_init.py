"""`phshape init TAKE`: a config drafted from a take (issue 22, item 10).

Every bundled take (and the C3D take `phshape simulate --format c3d` writes) is copied without
its config.toml; the draft must load, name the same base, tip, levels, junctions and axes as the
bundled config, and give compare-curves the same summary. What the draft cannot know (actuator
radii and angles, tube or tendon, the payload, the lengths table) must not change that summary.
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.pipeline.init import HEADER_PREFIX, is_own_draft
from phshape.pipeline.inspect import inspect_take
from phshape.take.config import load_config

runner = CliRunner()
CBHA = DATA.parent / "configs" / "cbha.toml"
CSV_TAKES = ["cbha_trajectory", "cbha_workspace", "tdcr3x4_trajectory",
             *[f"cbha_loaded/{p.name}" for p in sorted((DATA / "cbha_loaded").iterdir())]]
#: compare-curves summary columns that count (exactly equal for every draft)
COUNTS = ["n_postures", "best_count", "n_no_solution", "n_common", "n_truth"]
#: summary columns in mm
MM = ["min_mm", "max_mm", "mean_mm", "mean_common_mm", "median_mm", "std_mm", "p95_mm",
      "truth_mean_mm", "truth_max_mm"]


def invoke(*args, code=0):
    res = runner.invoke(app, [*map(str, args)])
    assert res.exit_code == code, res.output
    return res


def bare_copy(src: Path, dst: Path, n_frames: int | None = None) -> Path:
    """The take folder ``src`` without its config.toml (its bundled config kept aside in
    ``dst/bundled/config.toml``, whose lengths table path then still resolves)."""
    if n_frames is None:
        dst.mkdir(parents=True)
        for name in ("take.csv", "take.c3d", "lengths.csv", "truth.parquet",
                     "truth_frames.parquet", "config.toml"):
            if (src / name).is_file():
                shutil.copy(src / name, dst / name)
    else:
        cut_take(src, dst, n_frames)
        shutil.copy(src / "truth.parquet", dst / "truth.parquet")
    (dst / "bundled").mkdir()
    text = (dst / "config.toml").read_text().replace('file = "lengths.csv"',
                                                      'file = "../lengths.csv"')
    (dst / "bundled" / "config.toml").write_text(text)
    (dst / "config.toml").unlink()
    return dst


def same_roles(draft, bundled, *, layout_atol: float | None = None) -> None:
    """The draft names the same ends (source, entity, axes, offsets), levels and junctions."""
    for end in ("base", "tip"):
        a, b = getattr(draft, end), getattr(bundled, end)
        assert (a.source, a.rigid_body, a.markers, a.cluster) == \
            (b.source, b.rigid_body, b.markers, b.cluster), end
        assert (a.tangent_axis, a.x_axis) == (b.tangent_axis, b.x_axis), end
        if layout_atol is None:
            assert a.offset_mm == b.offset_mm and a.cluster_layout_mm == b.cluster_layout_mm
        else:   # drafted from the tube markers that ride with the plate (0.3 mm noise)
            np.testing.assert_allclose(np.asarray(a.cluster_layout_mm) + a.offset_mm,
                                       np.asarray(b.cluster_layout_mm) + b.offset_mm,
                                       atol=layout_atol)
    key = [(lv.name, lv.markers, lv.rigid_body, lv.cluster, lv.role, lv.section)
           for lv in bundled.levels]
    assert [(lv.name, lv.markers, lv.rigid_body, lv.cluster, lv.role, lv.section)
            for lv in draft.levels] == key
    assert draft.robot.sections == bundled.robot.sections
    assert draft.junction_levels == bundled.junction_levels
    assert draft.capture.length_units == bundled.capture.length_units
    if bundled.lengths is not None:
        assert draft.lengths is not None
        assert (draft.lengths.total, draft.lengths.section1, draft.lengths.columns) == \
            (bundled.lengths.total, bundled.lengths.section1, bundled.lengths.columns)
        assert draft.lengths.file.resolve() == bundled.lengths.file.resolve()


def summary(take: Path, config: Path, out: Path) -> pd.DataFrame:
    invoke("compare-curves", take, "--config", config, "--out", out, "--quiet")
    return pd.read_csv(out / "summary.csv").set_index("curve")


def same_summary(a: pd.DataFrame, b: pd.DataFrame, atol_mm: float) -> None:
    assert list(a.index) == list(b.index)
    assert (a[COUNTS] == b[COUNTS]).all().all(), (a[COUNTS], b[COUNTS])
    np.testing.assert_allclose(a[MM].to_numpy(float), b[MM].to_numpy(float), rtol=0,
                               atol=atol_mm)


@pytest.fixture(scope="module")
def c3d_take(tmp_path_factory) -> Path:
    """The C3D take `simulate --format c3d` writes (32 frames), without its config."""
    root = tmp_path_factory.mktemp("c3d")
    invoke("simulate", "--config", CBHA, "--out", root / "sim", "--mode", "random", "--frames",
           "32", "--seed", "5", "--occlusion", "0.02", "--format", "c3d", "--quiet")
    return bare_copy(root / "sim", root / "take")


# ---------------------------------------------------------------------------------------------
# The draft: roles, axes, levels
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", CSV_TAKES)
def test_draft_names_what_the_bundled_config_names(name, tmp_path):
    take = bare_copy(DATA / name, tmp_path / "take")
    res = invoke("init", take)
    cfg_path = take / "config.toml"
    assert f"wrote {cfg_path}" in res.stdout and "confirm before use" in res.stdout
    draft, bundled = load_config(cfg_path), load_config(take / "bundled" / "config.toml")
    same_roles(draft, bundled)
    # section lengths are the median polyline chord: near the simulated arm's, never above
    # the arc the simulation stretched (tube arms lengthen under pressure, at most ~30 %)
    ratio = np.asarray(draft.robot.section_lengths_mm) / bundled.robot.section_lengths_mm
    assert np.all((ratio > 0.9) & (ratio < 1.35)), ratio
    # the plausibility check it printed is inspect --config's
    reach = inspect_take(take / "take.csv", config=cfg_path)["reach"]
    assert reach["plausible"]
    assert f"median base to tip {reach['median_base_tip_mm']:.1f} mm" in res.stdout


def test_c3d_draft_builds_the_plate_layouts_from_the_tube_markers(c3d_take):
    invoke("init", c3d_take / "take.c3d")
    draft = load_config(c3d_take / "config.toml")
    bundled = load_config(c3d_take / "bundled" / "config.toml")
    # marker noise 0.3 mm, 32 frames: the layout (origin = backbone point) to within 1 mm
    same_roles(draft, bundled, layout_atol=1.0)


def test_parquet_take_gives_the_same_draft_as_its_csv(tmp_path):
    take = bare_copy(DATA / "cbha_trajectory", tmp_path / "csv", n_frames=60)
    pq = tmp_path / "pq" / "take.parquet"
    invoke("convert", take / "take.csv", pq)
    shutil.copy(take / "lengths.csv", pq.parent / "lengths.csv")
    a = invoke("init", take / "take.csv", "--out", "-", "--quiet").stdout
    b = invoke("init", pq, "--out", "-", "--quiet").stdout
    strip = [ln for ln in a.splitlines()[1:] if "take.csv" not in ln]
    assert strip == [ln for ln in b.splitlines()[1:] if "take.parquet" not in ln]


def test_a_file_without_units_gets_a_guess_to_confirm(tmp_path):
    take = bare_copy(DATA / "cbha_trajectory", tmp_path / "t", n_frames=40)
    csv = take / "take.csv"
    text = csv.read_text()
    assert ",Length Units,Meters" in text
    csv.write_text(text.replace(",Length Units,Meters", "", 1))
    res = invoke("init", take)
    cfg = load_config(take / "config.toml")
    assert cfg.capture.length_units == "m"
    assert "[capture] length_units = 'm'" in res.stdout.split("confirm before use")[1]
    bundled = load_config(take / "bundled" / "config.toml")
    same_roles(cfg, replace(bundled, capture=cfg.capture))


def test_a_take_with_one_body_is_refused_with_the_reason(tmp_path):
    take = tmp_path / "t"
    take.mkdir()
    lines = (DATA / "cbha_trajectory" / "take.csv").read_text().splitlines()[:12]
    # keep only the Frame, Time and the Base rigid body's columns
    keep = [0, 1, *[i for i, t in enumerate(lines[3].split(",")) if t == "Base"]]
    out = [lines[0], lines[1]] + [",".join(ln.split(",")[i] for i in keep) for ln in lines[2:]]
    (take / "take.csv").write_text("\n".join(out) + "\n")
    res = invoke("init", take, code=3)
    assert "holds 1 rigid body and 0 groups" in res.output
    assert not (take / "config.toml").exists()


# ---------------------------------------------------------------------------------------------
# Writing: never over a file init did not write, atomically, stdout on request
# ---------------------------------------------------------------------------------------------
def test_existing_files_are_never_replaced_unless_an_unedited_draft(tmp_path):
    take = bare_copy(DATA / "cbha_trajectory", tmp_path / "t", n_frames=40)
    cfg = take / "config.toml"
    mine = b"# my own config\n[robot]\n"
    cfg.write_bytes(mine)
    for args in ((), ("--overwrite",)):
        res = invoke("init", take, *args, code=3)
        assert "nothing written" in res.output
        assert cfg.read_bytes() == mine
    cfg.unlink()
    invoke("init", take)
    first = cfg.read_bytes()
    assert first.startswith(HEADER_PREFIX.encode()) and is_own_draft(cfg)
    assert "exists" in invoke("init", take, code=3).output          # no flag: refused
    invoke("init", take, "--overwrite")                               # unedited draft: replaced
    assert cfg.read_bytes() == first
    edited = first.replace(b'name = "CBHA"', b'name = "my arm"')
    cfg.write_bytes(edited)
    assert not is_own_draft(cfg)
    res = invoke("init", take, "--overwrite", code=3)
    assert "edited since" in res.output and cfg.read_bytes() == edited
    # a copied header on a user's file proves nothing
    forged = first.split(b"\n", 1)[0] + b"\n# my notes\n"
    cfg.write_bytes(forged)
    invoke("init", take, "--overwrite", code=3)
    assert cfg.read_bytes() == forged
    assert sorted(p.name for p in take.iterdir()) == ["bundled", "config.toml", "lengths.csv",
                                                      "take.csv", "truth.parquet"]


def test_out_dash_prints_a_loadable_config_and_writes_nothing(tmp_path):
    take = bare_copy(DATA / "cbha_workspace", tmp_path / "t", n_frames=40)
    before = sorted(p.name for p in take.iterdir())
    res = invoke("init", take / "take.csv", "--out", "-")
    assert sorted(p.name for p in take.iterdir()) == before
    path = tmp_path / "printed.toml"
    path.write_text(res.stdout)
    assert is_own_draft(path)
    # a config elsewhere: the lengths table beside the take is not referenced from there
    cfg = load_config(path)
    assert cfg.base.rigid_body == "Base" and [lv.name for lv in cfg.levels] == [
        "mid1", "junction", "mid2"]
    other = invoke("init", take, "--out", tmp_path / "sub" / "robot.toml", "--quiet")
    assert other.stdout == "" and load_config(tmp_path / "sub" / "robot.toml").lengths is None


# ---------------------------------------------------------------------------------------------
# compare-curves with the draft
# ---------------------------------------------------------------------------------------------
#: the three robots, and the lightest and heaviest payloads of the loaded set (the other six
#: loaded takes share their config and are checked by the draft-vs-bundled test above)
COMPARE_TAKES = ["cbha_trajectory", "cbha_workspace", "tdcr3x4_trajectory",
                 "cbha_loaded/mass_0g", "cbha_loaded/mass_350g"]


@pytest.mark.slow
@pytest.mark.parametrize("name", COMPARE_TAKES)
def test_compare_curves_gives_the_same_summary_with_the_draft(name, tmp_path):
    take = bare_copy(DATA / name, tmp_path / "take", n_frames=60)
    invoke("init", take, "--quiet")
    a = summary(take, take / "config.toml", tmp_path / "draft")
    b = summary(take, take / "bundled" / "config.toml", tmp_path / "bundled")
    same_summary(a, b, atol_mm=1e-9)      # the same poses: the same numbers


@pytest.mark.slow
def test_compare_curves_on_the_c3d_take_with_the_draft(c3d_take, tmp_path):
    invoke("init", c3d_take, "--quiet", "--overwrite")
    a = summary(c3d_take, c3d_take / "config.toml", tmp_path / "draft")
    b = summary(c3d_take, c3d_take / "bundled" / "config.toml", tmp_path / "bundled")
    # the plate layouts are estimated from markers with 0.3 mm noise: every count equal, every
    # statistic in mm within half that noise
    same_summary(a, b, atol_mm=0.5)
    np.testing.assert_allclose(a["mean_mm"], b["mean_mm"], atol=0.05)


@pytest.mark.slow
def test_the_values_to_confirm_do_not_change_the_summary(tmp_path):
    take = bare_copy(DATA / "cbha_trajectory", tmp_path / "take", n_frames=60)
    invoke("init", take, "--quiet")
    text = (take / "config.toml").read_text()
    other = (text.replace("tube_radius_mm = [28.0, 18.0]", "tube_radius_mm = [12.0, 6.0]")
             .replace("tube_angles_deg = [90.0, 210.0, 330.0]",
                      "tube_angles_deg = [0.0, 120.0, 240.0]")
             .replace('actuator = "tube"', 'actuator = "tendon"')
             .replace("# mass_g = 0.0", "mass_g = 250.0")
             .replace("# [take]", "[take]")
             .replace("section = 1", ""))
    lengths = other.index("[lengths]")
    other = other[:lengths] + other[other.index("[take]"):]
    assert other.count("[take]") == 1 and "[lengths]" not in other
    (take / "confirmed.toml").write_text(other)
    assert load_config(take / "confirmed.toml").robot.actuator == "tendon"
    a = summary(take, take / "config.toml", tmp_path / "draft")
    b = summary(take, take / "confirmed.toml", tmp_path / "confirmed")
    same_summary(a, b, atol_mm=1e-9)


def test_a_file_that_appears_while_writing_is_not_replaced(tmp_path, monkeypatch):
    import phshape.pipeline.init as init

    target = tmp_path / "config.toml"
    real = init.publish_mode

    def racing(path, **kw):          # another program creates the file meanwhile
        target.write_text("theirs\n")
        real(path, **kw)

    monkeypatch.setattr(init, "publish_mode", racing)
    with pytest.raises(init.InputError, match="appeared while the draft was written"):
        init.write_draft(target, f"{HEADER_PREFIX}00\n")
    assert target.read_text() == "theirs\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.toml"]   # no temporary left


def test_without_junction_names_the_lengths_table_sets_the_sections(tmp_path):
    take = bare_copy(DATA / "cbha_trajectory", tmp_path / "t", n_frames=60)
    csv = take / "take.csv"
    csv.write_text(csv.read_text().replace("CBHA:junction_", "CBHA:ring_"))
    res = invoke("init", take)
    cfg = load_config(take / "config.toml")
    # the CBHA table (l1..l3, L1..L3) says 2 sections; the middle level is nearest to half
    # the arm by median arc position
    assert cfg.robot.sections == 2 and cfg.junction_levels == ((1, "ring"),)
    assert "'ring' ends section 1; the level nearest to the section end" in res.stdout


def test_the_help_example_runs_and_writes_nothing(tmp_path, monkeypatch):
    text = invoke("init", "--help").stdout
    example = text.rsplit("Example:", 1)[1].strip().splitlines()[0]
    assert example.startswith("phshape init ") and example.endswith("--out -")
    monkeypatch.chdir(DATA.parent)
    before = sorted(p.name for p in (DATA / "cbha_trajectory").iterdir())
    res = invoke(*example.split()[1:])
    assert res.stdout.startswith(HEADER_PREFIX)
    assert sorted(p.name for p in (DATA / "cbha_trajectory").iterdir()) == before


def test_every_guess_says_how_and_every_confirm_is_listed(tmp_path):
    take = bare_copy(DATA / "tdcr3x4_trajectory", tmp_path / "t", n_frames=40)
    res = invoke("init", take)
    text = (take / "config.toml").read_text()
    confirm = res.stdout.split("confirm before use", 1)[1]
    guessed = ("length_units", "up_axis", "sections", "section_lengths_mm", "actuator",
               "tube_radius_mm", "tube_angles_deg", "tangent_axis", "x_axis", "offset_mm",
               "section")
    seen = set()
    for line in text.splitlines():
        key = line.split("=", 1)[0].strip()
        if key in guessed:
            seen.add(key)
            assert "  # " in line, line                       # how it was guessed
            if "CONFIRM" in line:
                assert key in confirm, key                   # and listed to confirm
    assert seen == set(guessed)
    for word in ("tube_radius_mm", "tube_angles_deg", "actuator", "mass_g", "[lengths]",
                 "x_axis", "section"):
        assert word in confirm, word
