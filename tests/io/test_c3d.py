"""C3D input and output (phshape.io.c3d), checked against the file's own bytes.

The oracle is ``support.c3d_bytes``: a parser of the C3D header, parameter section and point block
written from the format reference, sharing no code with ezc3d or phshape.io.c3d. The real file is
a Vicon Nexus export from the ezc3d repository (tests/io/data/README.md, MIT).
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from support.c3d_bytes import parse, write_int_c3d

from phshape.errors import CaptureFormatError
from phshape.geometry.rigid import fit_cluster, layout_from_frames
from phshape.io import detect_format, read_c3d, read_take, write_c3d, write_take_parquet
from phshape.pipeline.inspect import inspect_take

VICON = Path(__file__).with_name("data") / "ezc3d_Vicon.c3d"


@pytest.fixture(scope="module")
def vicon():
    return read_c3d(VICON), parse(VICON.read_bytes())


def test_vicon_fingerprint_against_its_header_and_parameters(vicon):
    cap, raw = vicon
    # Header words (bytes 3-24) and POINT parameters as the oracle reads them ...
    assert (raw.n_points, raw.first_frame, raw.last_frame, raw.frame_rate) == (51, 1, 580, 100.0)
    assert raw.scale < 0 and raw.params[("POINT", "UNITS")] == "mm"
    # ... and what the reader makes of them.
    assert cap.n_frames == raw.n_frames == 580
    assert cap.frame[0] == raw.first_frame and cap.frame[-1] == raw.last_frame
    assert cap.export_frame_rate == cap.capture_frame_rate == raw.frame_rate
    assert cap.length_units == "mm" and cap.extra["length_units_source"] == "file"
    np.testing.assert_allclose(cap.time[:3], [0.0, 0.01, 0.02])
    labels = raw.params[("POINT", "LABELS")]
    assert cap.names("Marker") == labels
    assert sum(n.startswith("boite:") for n in labels) == 8
    assert sum(n.startswith("Daphnee:") for n in labels) == 43
    assert cap.extra["analog_channels"] == raw.params[("ANALOG", "USED")][0] == 38
    assert cap.extra["analog_rate"] == 2000.0


def test_vicon_missing_samples_and_values_match_the_raw_point_block(vicon):
    cap, raw = vicon
    xyz = cap.data.reshape(cap.n_frames, -1, 3)
    missing = np.isnan(xyz).any(axis=2)
    # Vicon marks a missing sample by a negative residual word (coordinates are still written).
    np.testing.assert_array_equal(missing, raw.residual_word < 0)
    assert missing.sum() == 305
    np.testing.assert_array_equal(missing.sum(axis=0)[:4], [6, 5, 10, 3])
    assert np.isnan(xyz).sum() == 3 * 305   # all three coordinates, never one alone
    np.testing.assert_array_equal(xyz[~missing], raw.xyz[~missing])   # float storage: exact
    # describe() (what inspect prints) counts the same.
    info = cap.describe()
    fractions = {m["name"]: m["missing_fraction"] for m in info["markers"]}
    assert fractions["boite:droite_int"] == pytest.approx(10 / 580, abs=1e-6)


def test_vicon_box_is_a_rigid_cluster(vicon):
    """The box's 8 markers fitted as one rigid body (Kabsch) against scipy's align_vectors."""
    cap, _ = vicon
    names = [n for n in cap.names("Marker") if n.startswith("boite:")]
    pts = np.stack([cap.position("Marker", n) for n in names], axis=1)
    layout = layout_from_frames(pts)
    fit = fit_cluster(layout, pts)
    assert fit.tracked.all()                     # never fewer than 3 of the 8 markers lost
    # Independent oracle, frame by frame on the markers seen (frames with gaps included).
    seen = np.isfinite(pts[..., 0])
    frames = [0, 100, 300, *np.flatnonzero(~seen.all(axis=1))[:5]]
    for f in frames:
        m = seen[f]
        a = pts[f, m] - pts[f, m].mean(axis=0)
        b = layout[m] - layout[m].mean(axis=0)
        rot, _ = Rotation.align_vectors(a, b)
        np.testing.assert_allclose(fit.rotation[f], rot.as_matrix(), atol=1e-9)
        solved = fit.rotation[f] @ layout[m].T + fit.position[f][:, None]
        err = np.linalg.norm(solved.T - pts[f, m], axis=1).mean()
        assert fit.mean_error[f] == pytest.approx(err, rel=1e-9)
    # The box is rigid (pairwise marker distances vary by < 0.5 mm, a fact about the data that
    # does not use the fit), so its typical residual is of that size; a subject's skin markers
    # are not rigid and their residual is an order of magnitude larger.
    pair = np.linalg.norm(pts[:, :, None] - pts[:, None], axis=-1)
    assert np.nanmax(np.nanstd(pair, axis=0)) < 0.5
    assert np.nanmedian(fit.mean_error) < 0.5
    body = [n for n in cap.names("Marker") if n.startswith("Daphnee:")][:8]
    soft_pts = np.stack([cap.position("Marker", n) for n in body], axis=1)
    soft = fit_cluster(layout_from_frames(soft_pts), soft_pts)
    assert np.nanmedian(soft.mean_error) > 10 * np.nanmedian(fit.mean_error)


def test_integer_storage_scale_and_per_point_units(tmp_path):
    rng = np.random.default_rng(4)
    xyz = np.round(rng.uniform(-300, 300, (5, 3, 3)) * 10) / 10      # multiples of the scale
    invalid = np.zeros((5, 3), bool)
    invalid[1, 0] = invalid[4, 2] = True
    path = tmp_path / "int.c3d"
    path.write_bytes(write_int_c3d(["Arm:a", "Arm:b", "c"], xyz, scale=0.1, rate=250.0,
                                   first_frame=17, units=["cm", "mm", "m"], invalid=invalid))
    raw = parse(path.read_bytes())
    assert raw.scale == pytest.approx(0.1) and raw.first_frame == 17
    cap = read_take(path)
    assert detect_format(path) == "c3d"
    np.testing.assert_array_equal(cap.frame, np.arange(17, 22))
    assert cap.export_frame_rate == 250.0
    assert cap.length_units == "mm"                    # mixed units are converted to mm
    got = cap.data.reshape(5, 3, 3)
    want = xyz * np.array([10.0, 1.0, 1000.0])[None, :, None]
    want[invalid] = np.nan
    np.testing.assert_allclose(got, want, rtol=1e-6)   # POINT:SCALE is a float32
    assert np.isnan(got[invalid]).all() and not np.isnan(got[~invalid]).any()


@pytest.mark.parametrize(("units", "mm"), [("m", 1000.0), ("cm", 10.0), ("MM ", 1.0)])
def test_one_unit_for_all_points(tmp_path, units, mm):
    xyz = np.full((2, 1, 3), 1.5)
    path = tmp_path / "u.c3d"
    path.write_bytes(write_int_c3d(["p"], xyz, scale=0.5, rate=100.0, first_frame=1,
                                   units=units))
    cap = read_take(path)
    assert cap.length_units == units.strip().lower()
    np.testing.assert_allclose(cap.position("Marker", "p"), xyz[:, 0] * mm, rtol=1e-6)


def test_unknown_unit_is_an_error_naming_the_file(tmp_path):
    path = tmp_path / "inch.c3d"
    path.write_bytes(write_int_c3d(["p"], np.ones((2, 1, 3)), scale=1.0, rate=100.0,
                                   first_frame=1, units="in"))
    with pytest.raises(CaptureFormatError, match=r"inch\.c3d.*POINT:UNITS 'in'"):
        read_take(path)


def test_write_read_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    pts = rng.normal(scale=200.0, size=(7, 4, 3))
    pts[2, 1] = np.nan
    pts[5, 3] = np.nan
    labels = ["Subject:LASI", "Subject:RASI", "Base:Marker1", "x"]
    out = write_c3d(tmp_path / "t.c3d", labels, pts, frame_rate=120.0, first_frame=5,
                    length_units="cm")
    raw = parse(out.read_bytes())
    assert (raw.first_frame, raw.last_frame, raw.frame_rate) == (5, 11, 120.0)
    assert raw.params[("POINT", "LABELS")] == labels
    assert raw.params[("POINT", "UNITS")] == "cm"
    np.testing.assert_array_equal(raw.residual_word < 0, np.isnan(pts[..., 0]))
    cap = read_take(out)
    assert cap.names("Marker") == labels and cap.length_units == "cm"
    np.testing.assert_array_equal(cap.frame, np.arange(5, 12))
    np.testing.assert_allclose(cap.data.reshape(7, 4, 3), pts, rtol=1e-6, atol=1e-4)  # float32
    assert [p.name for p in tmp_path.iterdir()] == ["t.c3d"]       # no temporary left behind


def test_c3d_to_parquet_keeps_everything_inspect_reports(tmp_path):
    pts = np.arange(2 * 3 * 3, dtype=float).reshape(2, 3, 3)
    src = write_c3d(tmp_path / "a.c3d", ["a", "b", "c"], pts, frame_rate=60.0, first_frame=3)
    cap = read_take(src)
    back = read_take(write_take_parquet(cap, tmp_path / "a.parquet"))
    assert detect_format(tmp_path / "a.parquet") == "parquet"
    assert back.columns == cap.columns
    np.testing.assert_array_equal(back.data, cap.data)
    np.testing.assert_array_equal(back.frame, [3, 4])
    a, b = cap.describe(), back.describe()
    a.pop("file"), b.pop("file")
    assert a == b


def test_detection_is_by_content_not_by_suffix(tmp_path):
    pts = np.zeros((3, 1, 3))
    c3d = write_c3d(tmp_path / "take.c3d", ["m"], pts, frame_rate=100.0)
    disguised = tmp_path / "take.dat"
    disguised.write_bytes(c3d.read_bytes())
    assert detect_format(disguised) == "c3d" and read_take(disguised).n_frames == 3
    csv = tmp_path / "csv.c3d"
    csv.write_text("Format Version,1.23\n")
    assert detect_format(csv) == "motive-csv"
    with pytest.raises(CaptureFormatError):
        read_take(csv)


def test_a_truncated_file_is_a_clear_error(tmp_path):
    c3d = write_c3d(tmp_path / "full.c3d", ["m"], np.zeros((50, 1, 3)), frame_rate=100.0)
    cut = tmp_path / "cut.c3d"
    cut.write_bytes(c3d.read_bytes()[:700])
    with pytest.raises(CaptureFormatError, match=r"cut\.c3d"):
        read_take(cut)


def test_samples_stored_as_zeros_are_missing_and_inspect_says_so(tmp_path):
    """Gaps written as (0, 0, 0) with a valid residual (non-standard writers) read as missing."""
    rng = np.random.default_rng(7)
    xyz = np.round(rng.uniform(100, 300, (6, 2, 3)) * 10) / 10
    xyz[2, 0] = 0.0                                   # a gap stored as zeros, residual 1
    xyz[4, 1] = 0.0
    xyz[5, 1, 0] = 0.0                                # one zero coordinate is a real sample
    path = tmp_path / "zeros.c3d"
    path.write_bytes(write_int_c3d(["a", "b"], xyz, scale=0.1, rate=100.0, first_frame=1,
                                   units="mm"))
    raw = parse(path.read_bytes())
    assert (raw.residual_word >= 0).all()             # the file itself marks no gap
    cap = read_take(path)
    got = cap.data.reshape(6, 2, 3)
    assert np.isnan(got[2, 0]).all() and np.isnan(got[4, 1]).all()
    assert np.isfinite(got[5, 1]).all() and np.isfinite(got[[0, 1, 3]]).all()
    assert cap.extra["zero_samples_as_missing"] == 2
    info = inspect_take(path)
    assert any("(0, 0, 0)" in w and w.startswith("2 marker samples") for w in info["warnings"])
