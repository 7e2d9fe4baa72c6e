"""Small synthetic Motive CSVs for the layouts and quirks the real fixtures do not cover."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from support.motive_text import V123, V124, V125, write

from phshape.errors import CaptureFormatError, InputError
from phshape.io import read_take

# ---- layouts --------------------------------------------------------------------------------

def test_v123_same_names_are_distinct_columns_and_blanks_are_nan(tmp_path):
    cap = read_take(write(tmp_path, V123))
    assert cap.format_version == "1.23"
    assert cap.entities() == [("Rigid Body", "Tip"), ("Rigid Body Marker", "Tip:Marker1"),
                              ("Marker", "Tip:Marker1")]
    np.testing.assert_array_equal(cap.frame, [3, 4, 5, 6])
    # Same name, different type: different columns and values.
    np.testing.assert_allclose(cap.position("Rigid Body Marker", "Tip:Marker1")[0],
                               [110.0, 210.0, 310.0])
    np.testing.assert_allclose(cap.position("Marker", "Tip:Marker1")[0], [111.0, 211.0, 311.0])
    # Empty cells are NaN; zeros stay zeros.
    tip = cap.position("Rigid Body", "Tip")
    assert np.isnan(tip[1]).all() and np.isnan(tip[2]).all()
    np.testing.assert_array_equal(tip[3], [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(cap.entity_missing("Rigid Body", "Tip"), [False, True, True, False])
    # Mean Marker Error converted to mm; Marker Quality unitless.
    np.testing.assert_allclose(cap.quality("Rigid Body", "Tip")[0], 0.105)
    np.testing.assert_allclose(cap.quality("Rigid Body Marker", "Tip:Marker1")[:2], [0.998, 0.997])
    assert cap.columns[7].axis == "" and cap.columns[7].property == "Mean Marker Error"
    assert cap.columns[0].id == "38A5CB7D"
    # Quaternion sign made continuous across the gap (frame 6 is -w of frame 3).
    q = cap.quaternion("Rigid Body", "Tip")
    np.testing.assert_allclose(q[3], [0, 0, 0, 1])
    assert cap.metadata["Take Notes"] == ""
    assert cap.capture_start_time.isoformat() == "2020-08-03T11:05:00.387000"


@pytest.mark.parametrize("crlf", [False, True])
@pytest.mark.parametrize("bom", [False, True])
def test_line_endings_and_bom_read_identically(tmp_path, crlf, bom):
    ref = read_take(write(tmp_path, V123, "ref.csv"))
    cap = read_take(write(tmp_path, V123, crlf=crlf, bom=bom))
    assert cap.columns == ref.columns
    assert cap.metadata == ref.metadata
    np.testing.assert_array_equal(cap.frame, ref.frame)
    np.testing.assert_array_equal(cap.data, ref.data)  # NaN positions equal too


def test_v124_timecode_and_centimetres(tmp_path):
    cap = read_take(write(tmp_path, V124))
    assert cap.extra["has_timecode"] is True
    assert list(cap.timecode) == ["15:26:46:12.02", "15:26:46:13.00", "15:26:46:14.01"]
    assert cap.length_units == "cm"
    assert cap.columns[0] == cap.columns[0].__class__("Marker", "A:m1", "Position", "X", "FB9B0")
    np.testing.assert_allclose(cap.position("Marker", "A:m1")[[0, 2]], [[15, 25, 35], [17, 27, 37]])
    assert np.isnan(cap.position("Marker", "A:m1")[1]).all()
    assert cap.metadata["Capture Start Time"].endswith("下午")
    assert cap.capture_start_time.isoformat() == "2026-01-05T15:26:46.120000"  # 下午 = PM


def test_v125_parent_row_mm_euler_noncontiguous(tmp_path):
    cap = read_take(write(tmp_path, V125))
    assert cap.format_version == "1.25"
    np.testing.assert_array_equal(cap.frame, [72210, 72211, 75773, 75774])
    assert cap.frame_gaps() == [(72211, 75773)]
    assert cap.length_units == "mm" and cap.rotation_type == "ZYX"
    assert cap.columns[-1].id == "9F:D842698FB0A611F0" and cap.columns[0].parent == ""
    np.testing.assert_allclose(cap.position("Rigid Body", "Base")[0], [1, 2, 3])
    # Euler: degrees, intrinsic, in the file's order, columns mapped by axis label.
    expected = Rotation.from_euler("ZYX", [30, 20, 10], degrees=True).as_quat()
    q = cap.quaternion("Rigid Body", "Base")[0]
    assert abs(abs(np.dot(q, expected)) - 1) < 1e-12
    # Not the extrinsic composition, nor XYZ order: the test can tell them apart.
    wrong = Rotation.from_euler("zyx", [30, 20, 10], degrees=True).as_quat()
    assert abs(abs(np.dot(q, wrong)) - 1) > 1e-3
    assert cap.metadata["Capture Start Frame"] == "87471"
    assert cap.capture_start_time.hour == 15
    # Zeros in the last row are data, not missing.
    assert not cap.entity_missing("Marker", "Unlabeled 1000")[3]


def test_comma_padded_blank_lines_and_quoted_cells(tmp_path):
    width = 17
    pad = "," * (width - 1)
    text = V123.replace("\n6,0.050000", f"\n{pad}\n\n6,0.050000") + pad + "\n" + pad + "\n"
    text = text.replace("3,0.025000,0,0,0,1", '"3","0.025000","0",0,0,1')
    cap = read_take(write(tmp_path, text))
    np.testing.assert_array_equal(cap.frame, [3, 4, 5, 6])
    np.testing.assert_array_equal(cap.data, read_take(write(tmp_path, V123, "r.csv")).data)


def test_short_blank_padding_lines_use_exact_fallback(tmp_path):
    assert read_take(write(tmp_path, V124, "ok.csv")).extra["engine"] == "pyarrow"
    text = V124 + ",,,\n,\n"
    cap = read_take(write(tmp_path, text))
    assert cap.extra["engine"] == "python"
    assert cap.n_frames == 3
    np.testing.assert_array_equal(cap.data, read_take(write(tmp_path, V124, "r.csv")).data)


def test_nan_text_is_missing(tmp_path):
    text = V124.replace("2,0.020000,15:26:46:14.01,1.7,2.7,3.7", "2,0.020000,x,NaN,NAN,nan")
    cap = read_take(write(tmp_path, text))
    assert np.isnan(cap.data[2]).all()


def test_length_units_override_and_missing(tmp_path):
    text = V124.replace(",Length Units,Centimeters", "")
    cap = read_take(write(tmp_path, text))
    assert cap.length_units is None
    with pytest.raises(InputError, match="length unit"):
        cap.position("Marker", "A:m1")
    cap_m = read_take(write(tmp_path, text), length_units="m")
    np.testing.assert_allclose(cap_m.position("Marker", "A:m1")[0], [1500, 2500, 3500])
    # An explicit unit overrides the file's.
    assert read_take(write(tmp_path, V124, "b.csv"), length_units="mm").length_units == "mm"
    with pytest.raises(CaptureFormatError, match="length unit"):
        read_take(write(tmp_path, V124, "c.csv"), length_units="inch")


def test_unknown_entity_message_lists_names(tmp_path):
    cap = read_take(write(tmp_path, V123))
    with pytest.raises(InputError, match=r"no Rigid Body named 'Base' \(the take has: Tip\)"):
        cap.position("Rigid Body", "Base")


# ---- rejections -------------------------------------------------------------------------------

LEGACY_11 = """\
comment,Exported from OptiTrack Tracking Tools
info,version,1.1
info,framecount,548
frame,0,0.000000,1,NAN,NAN
"""


@pytest.mark.parametrize(
    ("text", "name", "match"),
    [
        (LEGACY_11, "take.csv", r"take\.csv, line 1: this is a legacy 'OptiTrack Export Data'"),
        ("Format Version,1.1,Take Name,x\n", "take.csv", "Format Version 1.1 is the legacy"),
        ("Frame,Time (Seconds),X,Y,Z\n0,0.0,1,2,3\n", "take.csv", "no Motive header"),
        ("0,0.000000,1,2,3\n1,0.008333,1,2,3\n", "take.csv", "no Motive header"),
        (V123.replace(",", ";").replace(".", ","), "take.csv", "';' as the separator"),
        ("Asset Descriptions\nRigid Body,Tip,1\n", "Take_DataDescriptions.csv",
         "DataDescriptions CSV"),
        ("Force Plate 1,Sample Rate,1000\nFx,Fy,Fz\n", "fp.csv", "device CSV"),
        ("Format Version,1.23,Take Name,x\n\n", "take.csv", "no 'Frame,Time"),
        ("", "take.csv", "empty"),
        ("Format Version,abc\n", "take.csv", "unreadable Format Version"),
        ("Format Version,2.0\n", "take.csv", "unsupported Format Version 2.0"),
    ],
)
def test_rejected_files_say_what_they_are(tmp_path, text, name, match):
    with pytest.raises(CaptureFormatError, match=match):
        read_take(write(tmp_path, text, name))


def test_bad_number_names_line_and_column(tmp_path):
    text = V123.replace("0.120000,0.220000,0.320000", "0.120000,abc,0.320000")
    path = write(tmp_path, text, "take.csv")
    with pytest.raises(CaptureFormatError) as err:
        read_take(path)
    # the path as given, never a bare basename (several takes are often all take.csv)
    assert str(err.value) == f"{path}, line 9, column 12: expected a number, got 'abc'"
    assert (err.value.line, err.value.column) == (9, 12)


def test_decimal_comma_in_data_row_is_located(tmp_path):
    text = V124.replace("1.7,2.7,3.7", "1,7;2,7;3,7")
    with pytest.raises(CaptureFormatError, match=r"line 10, column \d+: .*(cells|number)"):
        read_take(write(tmp_path, text))


def test_truncated_last_row_is_an_error(tmp_path):
    text = V124.rstrip("\n")[:-4] + "\n"
    with pytest.raises(CaptureFormatError, match="line 10, column 6: 5 cells.*truncated"):
        read_take(write(tmp_path, text))


def test_duplicate_column_identity_is_rejected(tmp_path):
    text = V124.replace(",,,Position,Position,Position", ",,,Position,Position,Position") \
        .replace("Frame,Time (Seconds),TimeCode,X,Y,Z", "Frame,Time (Seconds),TimeCode,X,X,Z")
    with pytest.raises(CaptureFormatError, match="line 7, column 5: columns 4 and 5 are both"):
        read_take(write(tmp_path, text))


def test_non_integer_frame_and_empty_frame(tmp_path):
    with pytest.raises(CaptureFormatError, match="line 10, column 1: frame number '2.5'"):
        read_take(write(tmp_path, V124.replace("\n2,0.020000", "\n2.5,0.020000")))
    with pytest.raises(CaptureFormatError, match="line 10, column 1: the Frame cell is empty"):
        read_take(write(tmp_path, V124.replace("\n2,0.020000", "\n,0.020000")))


def test_unknown_units_and_rotation_type(tmp_path):
    with pytest.raises(CaptureFormatError, match="unknown Length Units 'Inches'"):
        read_take(write(tmp_path, V124.replace("Centimeters", "Inches")))
    with pytest.raises(CaptureFormatError, match="unknown Rotation Type 'Matrix'"):
        read_take(write(tmp_path, V124.replace("Quaternion", "Matrix")))


def test_binary_file_rejected(tmp_path):
    p = tmp_path / "take.tak"
    p.write_bytes(b"\x00\x01\x02TAK" * 10)
    with pytest.raises(CaptureFormatError, match="binary file"):
        read_take(p)


def test_missing_file(tmp_path):
    with pytest.raises(CaptureFormatError, match="no such file"):
        read_take(tmp_path / "nope.csv")
