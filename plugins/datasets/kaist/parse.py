"""A numba parser of the headerless numeric CSVs of the KAIST layout (encoder, FOG, lidar).

The parser runs over a memory-mapped file (no Python loop per row, no copy of the text: the memory
used is the result arrays). Integer columns are parsed exactly (never through a float); float64
columns equal Python's ``float()`` of each field exactly (fields beyond the kernel's exact fast
path are re-parsed by ``strtod``); float32 columns (lidar ranges) hold the kernel's float64 value
rounded to float32, without that re-parse. A bad field stops the parse with a code, its line and
column, from which ``parse_csv`` raises one ``DataError`` naming the file, the 1-based line and
what was expected.

Why a hand-written parser: no library reads these files with the same error reports. For a bad row
``parse_csv`` says which file, which 1-based line (blank lines counted) and column, and what was
expected; ``numpy.loadtxt`` gives a 0-based row, ``pandas.read_csv`` no row at all (and reads an
empty float field as NaN); ``pyarrow.csv.read_csv`` gives "Row #N" only in a file without blank
lines (its ``invalid_row_handler`` sees column-count errors only) and reads "nan" and empty fields
as nulls, which every column would have to be searched for afterwards. Nor is a library clearly
faster. ``python tools/bench_csv.py`` (2 shared cores under a load average of ~10, best
of 3, warm numba cache, every reader asked for exact int64 time stamps) measured:

====================  ======================  =====================  ======================
reader                lidar.csv 1e5 x 286,    encoder.csv 1e5 rows,  fog.csv 1e6 rows,
                      196 MB (3 decimals)     3.6 MB                 89 MB (17 digits)
====================  ======================  =====================  ======================
this parser           4.7 s                   0.036 s                3.1 s
numpy.loadtxt         10.2 s                  0.043 s                5.0 s
pandas.read_csv (c)   7.8 s                   0.028 s                0.94 s
pyarrow, 1 thread     6.4 s                   0.038 s                1.2 s
pyarrow, threads      7.3 s                   0.014 s                1.2 s
====================  ======================  =====================  ======================

Every reader gave bit-identical arrays. The lidar file dominates a drive and is fastest here. The
FOG file written with 17 significant digits (as ``write_fog`` does) is slower because those
fields leave the exact fast path and are re-parsed by ``strtod``: the same file without the
re-parse (float32 columns) takes 0.79 s; fields of at most 15 significant digits and a power of
ten within 1e+-22 never need it.
"""

from __future__ import annotations

import mmap
import os
from pathlib import Path

import numpy as np
from numba import njit

from pfslam.errors import DataError
from pfslam.guards import open_regular

_OK, _E_COLS, _E_EMPTY, _E_NOT_INT, _E_NON_NUMERIC, _E_NONFINITE, _E_INT_RANGE, _NEED_ROOM = range(8)
_POW10 = np.array([10.0 ** i for i in range(23)])
_INT64_MAX = 9223372036854775807


@njit(cache=True, inline="always")
def _is_space(c):
    return c == 32 or c == 9 or c == 13


@njit(cache=True)
def _count_rows(buf):
    """Number of non-blank lines and the field count of the first one."""
    n = 0
    first_cols = 0
    content = False
    commas = 0
    for i in range(buf.shape[0]):
        c = buf[i]
        if c == 10:
            if content:
                if n == 0:
                    first_cols = commas + 1
                n += 1
            content = False
            commas = 0
        else:
            if c == 44:
                commas += 1
            if not _is_space(c):
                content = True
    if content:
        if n == 0:
            first_cols = commas + 1
        n += 1
    return n, first_cols


@njit(cache=True)
def _is_word(buf, s, e, word):
    if e - s != len(word):
        return False
    for k in range(e - s):
        c = buf[s + k]
        if c >= 65 and c <= 90:
            c += 32
        if c != ord(word[k]):
            return False
    return True


@njit(cache=True)
def _field_end(buf, s, n):
    """End of the field starting at ``s`` (next comma or line end), trailing blanks trimmed."""
    e = s
    while e < n and buf[e] != 44 and buf[e] != 10:
        e += 1
    while e > s and _is_space(buf[e - 1]):
        e -= 1
    return e


@njit(cache=True)
def _bad_field(buf, s, e):
    """Why the field ``buf[s:e]`` is not a number."""
    if s == e:
        return _E_EMPTY
    j = s + 1 if (buf[s] == 43 or buf[s] == 45) else s
    if _is_word(buf, j, e, "nan") or _is_word(buf, j, e, "inf") or _is_word(buf, j, e, "infinity"):
        return _E_NONFINITE
    return _E_NON_NUMERIC


@njit(cache=True)
def _scan_int(buf, i, n):
    """Integer at ``i``: (code, value, index after it); code -1 when there is no digit."""
    neg = False
    if i < n and (buf[i] == 43 or buf[i] == 45):  # + -
        neg = buf[i] == 45
        i += 1
    start = i
    v = 0
    while i < n:
        c = buf[i]
        if c < 48 or c > 57:
            break
        d = c - 48
        if v > (_INT64_MAX - d) // 10:
            return _E_INT_RANGE, 0, i
        v = v * 10 + d
        i += 1
    if i == start:
        return -1, 0, i
    if i < n and (buf[i] == 46 or buf[i] == 101 or buf[i] == 69):  # . e E: not an integer
        return _E_NOT_INT, 0, i
    return _OK, -v if neg else v, i


@njit(cache=True)
def _scan_float(buf, i, n):
    """Decimal number at ``i``: (code, value, exact, index after it); code -1 without digits.

    ``exact`` when the value is correctly rounded (Clinger's fast path: at most 2**53 as an
    integer mantissa and a power of ten within 1e+-22); otherwise within a few ulp.
    """
    neg = False
    if i < n and (buf[i] == 43 or buf[i] == 45):
        neg = buf[i] == 45
        i += 1
    mant = 0
    exp10 = 0
    digits = 0
    inexact = False
    while i < n:
        c = buf[i]
        if c < 48 or c > 57:
            break
        if mant < 100000000000000000:
            mant = mant * 10 + (c - 48)
        else:
            exp10 += 1
            if c != 48:
                inexact = True
        digits += 1
        i += 1
    if i < n and buf[i] == 46:
        i += 1
        while i < n:
            c = buf[i]
            if c < 48 or c > 57:
                break
            if mant < 100000000000000000:
                mant = mant * 10 + (c - 48)
                exp10 -= 1
            elif c != 48:
                inexact = True
            digits += 1
            i += 1
    if digits == 0:
        return -1, 0.0, True, i
    if i < n and (buf[i] == 101 or buf[i] == 69):
        j = i + 1
        eneg = False
        if j < n and (buf[j] == 43 or buf[j] == 45):
            eneg = buf[j] == 45
            j += 1
        if j >= n or buf[j] < 48 or buf[j] > 57:
            return _E_NON_NUMERIC, 0.0, True, j
        ex = 0
        while j < n and buf[j] >= 48 and buf[j] <= 57:
            if ex < 100000:
                ex = ex * 10 + (buf[j] - 48)
            j += 1
        exp10 += -ex if eneg else ex
        i = j
    if mant == 0:
        v = 0.0
    elif (not inexact) and mant <= 9007199254740992 and exp10 >= -22 and exp10 <= 22:
        v = float(mant)
        if exp10 >= 0:
            v = v * _POW10[exp10]
        else:
            v = v / _POW10[-exp10]
    else:  # the caller re-parses these exactly where it matters
        inexact = True
        v = float(mant)
        x = exp10
        while x > 22 and v < 1e308:
            v *= 1e22
            x -= 22
        while x < -22 and v > 0.0:
            v /= 1e22
            x += 22
        if x >= 0:
            v = v * _POW10[x] if x <= 22 else np.inf
        else:
            v = v / _POW10[-x] if x >= -22 else 0.0
        if v > 1.7976931348623157e308:
            nd = 0
            m = mant
            while m > 0:
                m //= 10
                nd += 1
            if nd + exp10 > 309:  # >= 1e309: certainly beyond float64
                return _E_NONFINITE, 0.0, True, i
            v = 1.7976931348623157e308  # near the limit: the exact re-parse decides
    return _OK, -v if neg else v, not inexact, i


@njit(cache=True)
def _parse_kernel(buf, n_int, ints, floats, lines, record, fb_rc, fb_span, i, line, r, nfb):
    """Fill ``ints`` (N, n_int) and ``floats`` (N, F) from comma-separated text ``buf``, one pass.

    Starts at byte ``i`` (line ``line``, row ``r``, ``nfb`` inexact fields recorded so far).
    Returns (code, rows, line, col, tok_start, tok_end, n_fallback, resume_at); on error
    ``line`` is the 1-based line, ``col`` the 0-based column (or the number of fields for a
    column-count error). With ``record``, inexact float fields are recorded in ``fb_rc`` (row,
    col) / ``fb_span`` (start, end); when those are full the kernel returns ``_NEED_ROOM`` and
    where to resume (the start of the current row) so that the caller can grow them.
    """
    n = buf.shape[0]
    ncols = n_int + floats.shape[1]
    cap = fb_rc.shape[0]
    while i < n:
        while i < n and _is_space(buf[i]):
            i += 1
        if i >= n:
            break
        if buf[i] == 10:  # blank line
            line += 1
            i += 1
            continue
        ls = i
        nfb_row = nfb
        col = 0
        while True:
            while i < n and (buf[i] == 32 or buf[i] == 9):
                i += 1
            fs = i
            if col >= ncols:
                total = col + 1
                while i < n and buf[i] != 10:
                    if buf[i] == 44:
                        total += 1
                    i += 1
                return _E_COLS, r, line, total, ls, i, nfb, 0
            if col < n_int:
                code, iv, i = _scan_int(buf, i, n)
                if code == _OK:
                    ints[r, col] = iv
            else:
                code, fv, exact, i = _scan_float(buf, i, n)
                if code == _OK:
                    floats[r, col - n_int] = fv
                    if record and not exact:
                        if nfb == cap:
                            return _NEED_ROOM, r, line, 0, 0, 0, nfb_row, ls
                        fb_rc[nfb, 0] = r
                        fb_rc[nfb, 1] = col - n_int
                        fb_span[nfb, 0] = fs
                        fb_span[nfb, 1] = i
                        nfb += 1
            if code != _OK:
                fe = _field_end(buf, fs, n)
                if code == -1:
                    code = _bad_field(buf, fs, fe)
                return code, r, line, col, fs, fe, nfb, 0
            while i < n and _is_space(buf[i]):
                i += 1
            if i < n and buf[i] == 44:
                i += 1
                col += 1
                continue
            if i >= n or buf[i] == 10:
                col += 1
                break
            fe = _field_end(buf, fs, n)  # junk after a number: "12abc", "1.2.3"
            return _bad_field(buf, fs, fe), r, line, col, fs, fe, nfb, 0
        if col != ncols:
            return _E_COLS, r, line, col, ls, i, nfb, 0
        if r < lines.shape[0]:
            lines[r] = line
        r += 1
        i += 1
        line += 1
    return _OK, r, line, 0, 0, 0, nfb, 0


@njit(cache=True)
def _gather_tokens(buf, spans, width):
    out = np.zeros((spans.shape[0], width), dtype=np.uint8)
    for k in range(spans.shape[0]):
        s = spans[k, 0]
        m = min(spans[k, 1] - s, width)
        for j in range(m):
            out[k, j] = buf[s + j]
    return out


class _Mapped:
    """A read-only uint8 view of a file (memory-mapped; an empty array for an empty file)."""

    def __init__(self, path: Path):
        self.path = path
        if not os.path.lexists(path):
            raise DataError(path, "missing file")
        self._f = open_regular(path, "rb", "a CSV file")  # a FIFO or device: refused, never opened
        self._mm = None
        size = os.fstat(self._f.fileno()).st_size
        if size == 0:
            self.buf = np.zeros(0, dtype=np.uint8)
        else:
            if hasattr(mmap, "MAP_POPULATE"):  # Linux: fault the pages in at once
                self._mm = mmap.mmap(self._f.fileno(), 0, flags=mmap.MAP_SHARED | mmap.MAP_POPULATE,
                                     prot=mmap.PROT_READ)
            else:
                self._mm = mmap.mmap(self._f.fileno(), 0, access=mmap.ACCESS_READ)
            self.buf = np.frombuffer(self._mm, dtype=np.uint8)

    def close(self) -> None:
        self.buf = None  # release the exported buffer before closing the map
        if self._mm is not None:
            try:
                self._mm.close()
            except BufferError:
                pass  # a view is still alive (e.g. in a traceback): closed when collected
            self._mm = None
        self._f.close()

    def __enter__(self) -> "_Mapped":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _token(buf: np.ndarray, s: int, e: int) -> str:
    t = bytes(buf[s:min(e, s + 40)]).decode("utf-8", "replace")
    return t + ("..." if e - s > 40 else "")


def parse_csv(path: Path, n_int: int, n_float: int | None, float_dtype, columns: str):
    """Parse a headerless CSV: ``n_int`` leading integer columns then ``n_float`` float columns.

    ``n_float=None`` takes the count from the first row. ``columns`` describes the layout for
    error messages. Returns (ints (N, n_int) int64, floats (N, F), lines (N,) 1-based).
    """
    with _Mapped(path) as m:
        buf = m.buf
        n_rows, first_cols = _count_rows(buf)
        if n_rows == 0:
            raise DataError(path, f"no data rows (expected {columns})")
        if n_float is None:
            n_float = max(first_cols - n_int, 0)
            if n_float == 0:
                raise DataError(path, f"expected {columns}, got {first_cols} column(s)", 1)
        ncols = n_int + n_float
        ints = np.empty((n_rows, n_int), dtype=np.int64)
        floats = np.empty((n_rows, n_float), dtype=float_dtype)
        lines = np.empty(n_rows, dtype=np.int64)
        record = floats.dtype == np.float64  # float32 needs no exact re-parse
        fb_rc = np.empty((4096 if record else 0, 2), dtype=np.int64)
        fb_span = np.empty_like(fb_rc)
        i, line, r, nfb = 0, 1, 0, 0
        while True:
            code, r, line, col, ts, te, nfb, i = _parse_kernel(
                buf, n_int, ints, floats, lines, record, fb_rc, fb_span, i, line, r, nfb)
            if code != _NEED_ROOM:
                break
            grow = max(4096, fb_rc.shape[0])  # more inexact fields: double the room, resume
            fb_rc = np.concatenate([fb_rc, np.empty((grow, 2), dtype=np.int64)])
            fb_span = np.concatenate([fb_span, np.empty((grow, 2), dtype=np.int64)])
        if code != _OK:
            tok = _token(buf, ts, te)
            if code == _E_COLS:
                msg = f"expected {ncols} columns ({columns}), got {col}"
            elif code == _E_EMPTY:
                msg = f"column {col + 1} is empty"
            elif code == _E_NOT_INT and col == 0:
                msg = (f"time stamp {tok!r} is not an integer: KAIST time stamps are integer "
                       "nanoseconds (this looks like seconds)")
            elif code == _E_NOT_INT:
                msg = f"column {col + 1}: expected an integer, got {tok!r}"
            elif code == _E_NONFINITE:
                msg = (f"column {col + 1}: non-finite value {tok!r} (NaN, inf and values beyond "
                       "float64 are not allowed)")
            elif code == _E_INT_RANGE:
                msg = f"column {col + 1}: integer {tok!r} out of the int64 range"
            else:
                msg = f"column {col + 1}: non-numeric value {tok!r}"
            raise DataError(path, msg, line)
        if nfb and floats.dtype == np.float64:
            # fields outside the fast path: re-parse them exactly (vectorized strtod)
            width = int(np.max(fb_span[:nfb, 1] - fb_span[:nfb, 0]))
            raw = _gather_tokens(buf, fb_span[:nfb], width)
            exact = raw.view(f"S{width}").reshape(-1).astype(np.float64)
            floats[fb_rc[:nfb, 0], fb_rc[:nfb, 1]] = exact
            bad = ~np.isfinite(exact)
            if bad.any():
                k = int(np.argmax(bad))
                r, c = int(fb_rc[k, 0]), int(fb_rc[k, 1])
                s_, e_ = int(fb_span[k, 0]), int(fb_span[k, 1])
                raise DataError(path, f"column {n_int + c + 1}: non-finite value "
                                f"{_token(buf, s_, e_)!r} (beyond the float64 range)", int(lines[r]))
        del buf
    if floats.dtype != np.float64:
        bad = ~np.isfinite(floats)  # a float64 value beyond the float32 range
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise DataError(path, f"column {n_int + c + 1}: value out of the float32 range",
                            int(lines[r]))
    return ints, floats, lines
