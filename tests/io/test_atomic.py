"""io/atomic.py: the one atomic file writer and the one SHA-256 helper."""

from __future__ import annotations

import os
import stat

import pytest

from phshape.io.atomic import atomic_path, atomic_write_bytes, atomic_write_text, file_sha256


def test_sha256_matches_the_fips_180_2_test_vector(tmp_path):
    p = tmp_path / "t.csv"
    p.write_bytes(b"abc")
    assert file_sha256(p) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "data.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("interrupted")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["data.bin"]


def test_text_is_written_as_given_with_the_umask_mode(tmp_path):
    old = os.umask(0o027)
    try:
        out = atomic_write_text(tmp_path / "sub" / "a.csv", "x,y\r\n1,2\r\n")
        raw = atomic_write_bytes(tmp_path / "b.bin", b"\x00\x01")
    finally:
        os.umask(old)
    assert out.read_bytes() == b"x,y\r\n1,2\r\n"                  # no newline translation
    assert raw.read_bytes() == b"\x00\x01"
    assert stat.S_IMODE(out.stat().st_mode) == 0o640              # 0666 minus the umask
