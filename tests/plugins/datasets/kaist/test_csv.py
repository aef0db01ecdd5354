"""The KAIST sensor CSVs: round trips, exact parsing, every bad row (file, line, what), the cache."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from pfslam.errors import DataError
from pfslam.plugins.datasets.kaist import cache, reader
from pfslam.plugins.datasets.kaist.cache import CACHE_DIR
from pfslam.plugins.datasets.kaist.reader import read_encoder, read_fog, read_lidar
from pfslam.plugins.datasets.kaist.writer import write_encoder, write_fog, write_lidar
from pfslam.types import EncoderStream, FogStream, LidarStream

from .helpers import T0, make_streams, error_of


def test_csv_round_trips(tmp_path):
    enc, fog, lidar = make_streams(n_lidar=50, n_beams=286)
    write_encoder(tmp_path / "encoder.csv", enc)
    write_fog(tmp_path / "fog.csv", fog)
    write_lidar(tmp_path / "lidar.csv", lidar)
    e2 = read_encoder(tmp_path / "encoder.csv", cache=False)
    f2 = read_fog(tmp_path / "fog.csv", cache=False)
    l2 = read_lidar(tmp_path / "lidar.csv", 286, cache=False)
    np.testing.assert_array_equal(e2.t, enc.t)
    np.testing.assert_array_equal(e2.ticks, enc.ticks)
    assert e2.t.dtype == np.int64 and e2.ticks.dtype == np.int64
    np.testing.assert_array_equal(f2.t, fog.t)
    np.testing.assert_array_equal(f2.delta, fog.delta)  # lossless (~7k inexact fields: resumed parse)
    np.testing.assert_array_equal(l2.t, lidar.t)  # the ns stamps survive exactly
    assert l2.ranges.dtype == np.float32
    np.testing.assert_allclose(l2.ranges, lidar.ranges, rtol=0, atol=5e-4 + 1e-5)
    assert np.array_equal(l2.ranges == 0, lidar.ranges == 0)
    # the lidar text is what printf("%.3f") writes
    first = (tmp_path / "lidar.csv").read_text().splitlines()[0].split(",")
    assert first[0] == str(int(lidar.t[0]))
    assert first[1:] == ["%.3f" % v for v in lidar.ranges[0].tolist()]
    # inferred beam count
    assert read_lidar(tmp_path / "lidar.csv", cache=False).ranges.shape == (50, 286)


def test_fixed_point_writer_matches_printf_including_ties(tmp_path):
    rng = np.random.default_rng(1)
    vals = np.concatenate([rng.uniform(0, 200, 5000), [0.0625, 0.0005, 1.0005, 2.5, 79.9995, 0.0]])
    r = vals.astype(np.float32).reshape(1, -1)
    write_lidar(tmp_path / "l.csv", LidarStream(np.array([T0]), r))
    got = (tmp_path / "l.csv").read_text().strip().split(",")[1:]
    assert got == ["%.3f" % v for v in r[0].tolist()]
    write_lidar(tmp_path / "l0.csv", LidarStream(np.array([T0]), r[:, :5]), decimals=0)
    assert (tmp_path / "l0.csv").read_text().strip().split(",")[1:] == \
        ["%.0f" % v for v in r[0, :5].tolist()]


def test_float_parsing_is_exact(tmp_path):
    """Every float64 field equals Python's float() of its text, fast path or not."""
    rng = np.random.default_rng(2)
    v = np.concatenate([rng.normal(0, 1e-4, 300), rng.normal(0, 1e6, 100),
                        10.0 ** rng.uniform(-300, 300, 100) * rng.choice([-1, 1], 100)])
    fmts = ["%r", "%.17g", "%.6e", "%.3f", "%.25f", "%.20e", "%E", "%g"]
    texts = [fmts[i % len(fmts)] % x for i, x in enumerate(v.tolist())]
    texts += ["1", "-0", "+2.5", ".5", "5.", "1e5", "1E-5", "123456789012345678901234567890",
              "0.000000000000000000000000000001234567890123456789", "4.9e-324", "1.7976931348623157e308",
              "-1.7976931348623157e+308", str(int(np.finfo(np.float64).max))]
    texts += ["0"] * ((-len(texts)) % 3)
    rows = np.array(texts).reshape(-1, 3)
    lines = [f"{T0 + i * 1_000_000},{a},{b},{c}" for i, (a, b, c) in enumerate(rows)]
    (tmp_path / "fog.csv").write_text("\n".join(lines) + "\n")
    f = read_fog(tmp_path / "fog.csv", cache=False)
    expect = np.array([[float(x) for x in r] for r in rows])
    np.testing.assert_array_equal(f.delta, expect)


def test_tolerated_text_variants(tmp_path):
    p = tmp_path / "encoder.csv"
    p.write_bytes(b"\n  1544582648735466220 , 1,-2\r\n\r\n1544582648745466220,3, +4 \r\n"
                  b"1544582648755466220,5,6")  # blank lines, spaces, CRLF, no final newline
    e = read_encoder(p, cache=False)
    np.testing.assert_array_equal(e.t, [1544582648735466220, 1544582648745466220, 1544582648755466220])
    np.testing.assert_array_equal(e.ticks, [[1, -2], [3, 4], [5, 6]])


# --------------------------------------------------------------------------- bad CSV input

ENC = "encoder"
FOG = "fog"
LID = "lidar"


def _good_rows(kind: str, n: int = 5) -> list[str]:
    t = [T0 + i * 10_000_000 for i in range(n)]
    if kind == ENC:
        return [f"{ti},{10 * i},{11 * i}" for i, ti in enumerate(t)]
    if kind == FOG:
        return [f"{ti},1e-5,-2e-5,3.5e-4" for ti in t]
    return [f"{ti}," + ",".join(["1.5"] * 4) for ti in t]


def _read(kind: str, path: Path):
    if kind == ENC:
        return read_encoder(path, cache=False)
    if kind == FOG:
        return read_fog(path, cache=False)
    return read_lidar(path, 4, cache=False)


BAD_CASES = [
    # kind, row (1-based) to replace, replacement, expected message fragment
    (ENC, 3, f"{T0 + 20_000_000},1", "expected 3 columns (t_ns, left ticks, right ticks), got 2"),
    (ENC, 2, f"{T0 + 10_000_000},1,2,3", "expected 3 columns (t_ns, left ticks, right ticks), got 4"),
    (ENC, 4, f"{T0 + 30_000_000},1,", "column 3 is empty"),
    (ENC, 2, f"{T0 + 10_000_000},abc,2", "column 2: non-numeric value 'abc'"),
    (ENC, 2, f"{T0 + 10_000_000},1.5,2", "column 2: expected an integer, got '1.5'"),
    (ENC, 2, f"{T0 + 10_000_000},99999999999999999999,2", "out of the int64 range"),
    (ENC, 5, "1544582648.775466,1,2", "looks like seconds"),
    (ENC, 3, f"{T0 - 1},1,2", "earlier than the previous row's"),
    (ENC, 1, "-5,1,2", "negative time stamp"),
    (ENC, 3, f"{T0 + 20_000_000}x,1,2", "non-numeric"),
    (FOG, 2, f"{T0 + 10_000_000},nan,0,0", "column 2: non-finite value 'nan'"),
    (FOG, 3, f"{T0 + 20_000_000},0,-inf,0", "column 3: non-finite value '-inf'"),
    (FOG, 3, f"{T0 + 20_000_000},0,0,1e999", "non-finite"),
    (FOG, 2, f"{T0 + 10_000_000},1.8e308,0,0", "column 2: non-finite value '1.8e308' (beyond the float64"),
    (FOG, 4, f"{T0 + 30_000_000},0,1.2.3,0", "non-numeric value '1.2.3'"),
    (FOG, 4, f"{T0 + 30_000_000},0,1e,0", "non-numeric value '1e'"),
    (FOG, 5, f"{T0 + 40_000_000},0,0", "expected 4 columns (t_ns, d_roll, d_pitch, d_yaw), got 3"),
    (LID, 2, f"{T0 + 10_000_000},1,2,-0.5,3", "column 4: negative range -0.5"),
    (LID, 3, f"{T0 + 20_000_000},1,2,3", "expected 5 columns (t_ns + 4 ranges), got 4"),
    (LID, 3, f"{T0 + 20_000_000},1,2,3,4,5", "got 6"),
    (LID, 4, f"{T0 + 30_000_000},1,2,1e39,4", "float32 range"),
]


@pytest.mark.parametrize("kind,row,text,expect", BAD_CASES)
def test_bad_csv_rows_name_file_and_row(tmp_path, kind, row, text, expect):
    rows = _good_rows(kind)
    rows[row - 1] = text
    p = tmp_path / f"{kind}.csv"
    p.write_text("\n".join(rows) + "\n")
    err = error_of(_read, kind, p)
    assert err.row == row
    assert str(err).startswith(f"{p}:{row}: ")
    assert expect in str(err)


def test_blank_lines_count_in_row_numbers(tmp_path):
    p = tmp_path / "encoder.csv"
    rows = _good_rows(ENC)
    rows[3] = "x,1,2"
    p.write_text("\n\n".join(rows) + "\n")  # a blank line between rows: row 4 is line 7
    assert error_of(read_encoder, p, cache=False).row == 7


@pytest.mark.parametrize("kind", [ENC, FOG, LID])
def test_missing_and_empty_files(tmp_path, kind):
    p = tmp_path / f"{kind}.csv"
    err = error_of(_read, kind, p)
    assert str(p) in str(err) and "missing file" in str(err)
    p.write_text("\n \n")
    err = error_of(_read, kind, p)
    assert str(p) in str(err) and "no data rows" in str(err)


def test_integer_seconds_or_milliseconds_are_rejected(tmp_path):
    p = tmp_path / "fog.csv"
    t_ms = 1544582648735 + np.arange(10)  # 1 kHz in milliseconds
    p.write_text("".join(f"{t},0,0,0\n" for t in t_ms))
    err = error_of(read_fog, p, cache=False)
    assert "do not look like nanoseconds" in str(err) and err.row == 2
    p.write_text("".join(f"{t},0,0,0\n" for t in [1544582648, 1544582648, 1544582649, 1544582650]))
    assert "do not look like nanoseconds" in str(error_of(read_fog, p, cache=False))


def test_relative_nanosecond_times_are_fine(tmp_path):
    # a simulator may start its clock at 0: small ns values are valid
    p = tmp_path / "encoder.csv"
    p.write_text("".join(f"{i * 10_000_000},{i},{i}\n" for i in range(5)))
    np.testing.assert_array_equal(read_encoder(p, cache=False).t, np.arange(5) * 10_000_000)


def test_duplicate_timestamps_are_a_counted_skip(tmp_path):
    p = tmp_path / "lidar.csv"
    t = [T0, T0 + 100_000, T0 + 100_000, T0 + 100_000, T0 + 200_000]
    p.write_text("".join(f"{ti},{i},1,2,3\n" for i, ti in enumerate(t)))
    skipped: dict[str, int] = {}
    lid = read_lidar(p, 4, skipped=skipped, cache=False)
    assert skipped == {"lidar.csv:duplicate_timestamps": 2}
    np.testing.assert_array_equal(lid.t, [T0, T0 + 100_000, T0 + 200_000])
    np.testing.assert_array_equal(lid.ranges[:, 0], [0, 1, 4])  # the earlier duplicate is kept


def test_writers_refuse_what_the_reader_would_reject(tmp_path):
    with pytest.raises(ValueError):
        write_lidar(tmp_path / "l.csv", LidarStream(np.array([T0]), np.array([[np.inf]], np.float32)))
    with pytest.raises(ValueError):
        write_lidar(tmp_path / "l.csv", LidarStream(np.array([T0]), np.array([[-1.0]], np.float32)))
    with pytest.raises(ValueError):
        write_fog(tmp_path / "f.csv", FogStream(np.array([T0]), np.array([[0, np.nan, 0]])))
    with pytest.raises(ValueError):
        write_encoder(tmp_path / "e.csv", EncoderStream(np.array([0.5]), np.array([[1, 2]])))
    assert not any(tmp_path.iterdir())  # nothing half-written


# --------------------------------------------------------------------------- cache


def test_cache_is_used_and_invalidated(tmp_path, monkeypatch):
    enc, fog, lidar = make_streams(n_lidar=10, n_beams=4)
    p = tmp_path / "lidar.csv"
    write_lidar(p, lidar)
    a = read_lidar(p, 4)
    cache = tmp_path / CACHE_DIR / "lidar.csv.npz"
    assert cache.is_file()

    calls = []
    real_parse = reader.parse_csv
    monkeypatch.setattr(reader, "parse_csv", lambda *a, **k: calls.append(1) or real_parse(*a, **k))
    b = read_lidar(p, 4)
    assert calls == []  # served from the cache
    np.testing.assert_array_equal(a.ranges, b.ranges)
    np.testing.assert_array_equal(a.t, b.t)

    # a different expected beam count is not served from a cache made for 4 beams
    with pytest.raises(DataError, match="expected 6 columns"):
        read_lidar(p, 5)
    assert len(calls) == 1

    # the file changes (same size, new content and mtime): parsed again
    lines = p.read_text().splitlines()
    lines[0] = lines[0][:-1] + ("1" if lines[0][-1] != "1" else "2")
    p.write_text("\n".join(lines) + "\n")
    st = p.stat()
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    c = read_lidar(p, 4)
    assert len(calls) == 2
    assert not np.array_equal(c.ranges, a.ranges)
    np.testing.assert_array_equal(c.ranges[1:], a.ranges[1:])
    d = read_lidar(p, 4)
    assert len(calls) == 2  # and the new cache is used
    np.testing.assert_array_equal(c.ranges, d.ranges)

    # cache=False never touches it
    read_lidar(p, 4, cache=False)
    assert len(calls) == 3


def test_cache_keeps_skip_counts_and_survives_corruption(tmp_path):
    p = tmp_path / "encoder.csv"
    p.write_text(f"{T0},1,1\n{T0},2,2\n{T0 + 10_000_000},3,3\n")
    for _ in range(2):  # parsed, then cached
        skipped: dict[str, int] = {}
        e = read_encoder(p, skipped=skipped)
        assert skipped == {"encoder.csv:duplicate_timestamps": 1}
        np.testing.assert_array_equal(e.ticks, [[1, 1], [3, 3]])
    cache = tmp_path / CACHE_DIR / "encoder.csv.npz"
    cache.write_bytes(b"not a zip file")
    np.testing.assert_array_equal(read_encoder(p).ticks, [[1, 1], [3, 3]])
    assert np.load(cache)["ticks"].shape == (2, 2)  # rewritten


def test_unwritable_cache_is_skipped_silently(tmp_path, monkeypatch):
    p = tmp_path / "fog.csv"
    fog = make_streams(n_lidar=2)[1]
    write_fog(p, fog)

    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(cache, "save_npz", refuse)
    f = read_fog(p)
    np.testing.assert_array_equal(f.delta, fog.delta)
    assert not (tmp_path / CACHE_DIR / "fog.csv.npz").exists()
    if os.geteuid() != 0:  # a really read-only directory (root ignores permissions)
        monkeypatch.undo()
        ro = tmp_path / "ro"
        ro.mkdir()
        write_fog(ro / "fog.csv", fog)
        ro.chmod(0o555)
        try:
            np.testing.assert_array_equal(read_fog(ro / "fog.csv").delta, fog.delta)
            assert not (ro / CACHE_DIR).exists()
        finally:
            ro.chmod(0o755)
