"""The body of a CSV of equal-length columns, with the bytes ``fmt % value`` gives, fast.

:func:`plain_csv_text` is the reference: every cell formatted with ``fmt % v`` (``str(v)`` for
text), joined with commas and newlines (the bytes ``numpy.savetxt`` writes).
:func:`csv_body` gives the same bytes, or None where it cannot be sure to: in chunks of rows,
numpy computes each cell as fixed-width byte fields and packs them (see the comment above
:func:`csv_body`). It exists because ``bg.csv`` holds 216,000 rows for 100 evaluation
episodes: the reference takes about 0.55 s for them, this about 0.09 s.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np


def plain_csv_text(names: list[str], columns: dict[str, np.ndarray], formats: dict[str, str]) -> str:
    """The whole file, one ``fmt % v`` (or ``str(v)``) per cell: the reference the fast path matches."""
    cells = [_text_cells(n, columns[n]) if formats[n] == "%s" else
             _formatted(np.asarray(columns[n], dtype=np.float64), formats[n]) for n in names]
    lengths = {len(c) for c in cells}
    if len(lengths) > 1:
        raise ValueError(f"columns have different lengths: {sorted(lengths)}")
    body = "\n".join(map(",".join, zip(*cells)))
    return ",".join(names) + "\n" + (body + "\n" if body else "")


def _text_cells(name: str, values: np.ndarray) -> list[str]:
    """The cells of a text column; a value that would need CSV quoting is a ValueError."""
    cells = [str(v) for v in np.asarray(values).tolist()]
    bad = next((c for c in cells if any(ch in c for ch in ',"\r\n')), None)
    if bad is not None:
        raise ValueError(f"column {name!r}: {bad!r} holds a comma, quote or line break")
    return cells


def _formatted(values: np.ndarray, fmt: str) -> list[str]:
    """``fmt % v`` for every value, formatting each distinct value once where that pays."""
    if values.size == 0:
        return []
    unique, inverse = np.unique(values, return_inverse=True)
    negative_zero = bool(np.any((values == 0) & np.signbit(values)))  # unique() would merge -0.0 and 0.0
    if unique.size > values.size // 2 or negative_zero:
        return [fmt % v for v in values.tolist()]
    text = [fmt % v for v in unique.tolist()]
    return [text[i] for i in inverse.tolist()]


# --------------------------------------------------------------------------- the fast path
#
# Rows go in chunks of _ROWS. In a chunk, a row is laid out as a fixed sequence of byte fields
# ("segments"): for "%.4f" an optional sign byte, four-digit groups of the integer part, "."
# with the decimals, then "," (or "\n"). Each segment is an (n,) uint64 array (or one
# constant) holding up to 8 bytes, first byte lowest; they are packed back to back into an
# (n, words) little-endian uint64 matrix, whose bytes are the rows with filler (NUL) bytes in
# place of a missing sign, of leading zeros and after short text. Dropping the filler gives
# the file. Rows holding a cell the vector arithmetic cannot get exactly right (a decimal
# half-way case, a huge value, NaN or infinity) are left as filler and written by Python,
# ``fmt % v`` per cell, at their place.
#
# csv_body returns None whenever it cannot be sure to match plain_csv_text byte for byte (and
# error for error): then the plain path runs from scratch, which is always right. It raises
# no error that plain_csv_text would not raise, and none earlier (in column order).

_FIXED = re.compile(r"%\.([0-6])f")


def _digit_table() -> np.ndarray:
    """Four ASCII digits as one little-endian integer (first digit in the lowest byte), for
    k in 0..9999: zero-padded at k, with leading zeros as filler at 10000 + k (but "0" at
    10000), and at 20000 + k likewise but all filler at 20000 (an empty upper group)."""
    padded = (np.arange(10_000)[:, None] // 10 ** np.arange(3, -1, -1) % 10 + ord("0")).astype(np.uint8)
    stripped = padded.copy()
    for j in range(3):  # digit j is a leading zero where k < 10**(3 - j)
        stripped[np.arange(10_000) < 10 ** (3 - j), j] = 0
    upper = stripped.copy()
    upper[0] = 0
    table = np.concatenate([padded, stripped, upper])
    return np.frombuffer(table.tobytes(), dtype="<u4").astype(np.uint64)


_DIGITS = _digit_table()

Segment = tuple[int, "np.ndarray | int"]
"""(size, value): ``size`` (1..8) bytes of every row of a chunk, as one uint64 array or a constant."""

_ROWS = 1 << 14
"""Rows per chunk: a chunk's temporaries and byte matrix stay in the processor's cache."""


def csv_body(names: list[str], columns: dict[str, np.ndarray], formats: dict[str, str]) -> list[Any] | None:
    """The file's bytes after the header, as buffers to write in turn, or None: plain path."""
    prepared: list[_NumericColumn | _TextColumn] = []
    for name in names:
        fmt = formats[name]
        if fmt == "%s":
            column = _TextColumn.of(np.asarray(columns[name]), csv_safe=True)
        else:
            values = np.asarray(columns[name], dtype=np.float64)
            column = _NumericColumn.of(values, fmt) if values.ndim == 1 else None
        if column is None:
            return None
        prepared.append(column)
    if not prepared or len({c.size for c in prepared}) > 1 or prepared[0].size < 2:
        # No columns, a length mismatch (the plain path raises), no rows (just the header) or
        # one row, which the plain path writes as it always has: a lone empty cell as no line.
        return None
    pieces: list[Any] = []
    n = prepared[0].size
    for start in range(0, n, _ROWS):
        stop = min(start + _ROWS, n)
        segments: list[Segment] = []
        exact: np.ndarray | None = None
        for column in prepared:
            column_segments, column_exact = column.segments(start, stop)
            segments += column_segments
            segments.append((1, ord(",")))
            if column_exact is not None:
                exact = column_exact if exact is None else exact & column_exact
        segments[-1] = (1, ord("\n"))
        matrix = _pack(segments, stop - start)
        python_rows = np.zeros(0, dtype=np.intp) if exact is None else np.flatnonzero(~exact)
        matrix[python_rows] = 0
        flat = matrix.view(np.uint8).reshape(-1)
        keep = flat != 0
        body = flat[keep]
        row_bytes = 8 * matrix.shape[1]
        at = 0  # in body
        done = 0  # rows of the chunk in body[:at]
        for row in python_rows.tolist():
            upto = at + int(np.count_nonzero(keep[done * row_bytes:row * row_bytes]))
            pieces.append(body[at:upto])
            pieces.append((",".join(c.cell(start + row) for c in prepared) + "\n").encode("utf-8"))
            at, done = upto, row + 1
        pieces.append(body[at:])
    return pieces


def _pack(segments: list[Segment], n: int) -> np.ndarray:
    """The (n, words) little-endian uint64 matrix of the segments laid back to back."""
    words = -(-sum(size for size, _ in segments) // 8)
    constant = [0] * words
    varying: list[np.ndarray | None] = [None] * words

    def add(word: int, value: np.ndarray | int) -> None:
        if isinstance(value, int):
            constant[word] |= value & 0xFFFF_FFFF_FFFF_FFFF
        else:
            varying[word] = value if varying[word] is None else varying[word] | value

    at = 0
    for size, value in segments:
        word, shift = divmod(at, 8)
        add(word, value << (8 * shift) if shift else value)
        if shift + size > 8:  # the segment's last bytes go into the next word
            add(word + 1, value >> (8 * (8 - shift)))
        at += size
    matrix = np.empty((n, words), dtype="<u8")
    for word in range(words):
        if varying[word] is None:
            matrix[:, word] = constant[word]
        elif constant[word]:
            matrix[:, word] = varying[word] | np.uint64(constant[word])
        else:
            matrix[:, word] = varying[word]
    return matrix


class _NumericColumn:
    """``fmt % v`` over a 1-d float64 column, for ``%d`` and ``%.0f`` .. ``%.6f``."""

    def __init__(self, values: np.ndarray, fmt: str, decimals: int | None) -> None:
        self.values, self.fmt, self.decimals, self.size = values, fmt, decimals, values.size

    @staticmethod
    def of(values: np.ndarray, fmt: str) -> _NumericColumn | _TextColumn | None:
        match = _FIXED.fullmatch(fmt) if isinstance(fmt, str) else None
        if match is not None:
            return _NumericColumn(values, fmt, int(match[1]))
        if fmt == "%d":
            if not np.isfinite(values).all():
                return None  # "%d" % nan (or inf) raises: the plain path says which first
            return _NumericColumn(values, fmt, None)
        texts = _formatted(values, fmt)  # any other format: the plain path's cells, placed as text
        if set(map(type, texts)) != {str}:
            return None
        column = np.empty(len(texts), dtype=object)
        column[:] = texts
        return _TextColumn.of(column, csv_safe=False)

    def cell(self, row: int) -> str:
        return self.fmt % self.values[row].item()

    def segments(self, start: int, stop: int) -> tuple[list[Segment], np.ndarray]:
        """The rows' segments, and where they are exact (elsewhere, Python writes the row)."""
        values = self.values[start:stop]
        if self.decimals is None:
            return _int_segments(values)
        return _fixed_segments(values, self.decimals)


def _int_segments(values: np.ndarray) -> tuple[list[Segment], np.ndarray]:
    """``"%d" % v``, i.e. ``str(int(v))``, of finite values: exact where |v| < 2**50."""
    exact = np.abs(values) < 2.0**50
    whole = np.trunc(np.where(exact, values, 0.0))
    return _sign(whole < 0) + _integer_digits(np.abs(whole)), exact  # int(-0.5) == 0 prints "0"


def _fixed_segments(values: np.ndarray, decimals: int) -> tuple[list[Segment], np.ndarray]:
    """``"%.{decimals}f" % v``, exact where the returned mask is True.

    printf rounds the exact binary value of v: it prints round(|v| * 10**decimals), half to
    even, with a point before the last ``decimals`` digits, after a minus sign whenever v's
    sign bit is set (so -0.0 and -0.00001 give "-0.0000"). Why the vector version is exact:

    - s = |v| * 10.0**decimals is one correctly rounded product (10**decimals is exact), so
      it is within half an ulp, at most s * 2**-53, of the exact product S.
    - We take s < 2**40 only: then floor(s), frac = s - floor(s) (Sterbenz for s >= 1) and,
      where frac is in [0.25, 1], d = |frac - 0.5| are computed exactly (elsewhere d > 0.25).
    - Where d > s * 2**-44, 512 times that bound, no half-integer lies between s and S, and
      S is no tie, so S rounds to np.rint(s). Other rows (exact ties such as 0.125 -> "0.12"
      among them; for glucose values with 4 decimals, about one cell in four million) are
      written by Python, as are NaN and infinities (the comparisons are False there).
    - m = rint(s) < 2**40 is an integer-valued float; floor(m / 10**decimals) is exact (its
      rounding error is below 10**-decimals for m < 2**53), and so is the remainder.
    """
    with np.errstate(over="ignore", invalid="ignore"):  # huge values, infinities and NaN: not exact
        scaled = np.abs(values) * 10.0**decimals
        frac = scaled - np.floor(scaled)
        exact = (scaled < 2.0**40) & (np.abs(frac - 0.5) > scaled * 2.0**-44)
    rounded = np.rint(np.where(exact, scaled, 0.0))
    sign = _sign(np.signbit(values))
    if decimals == 0:
        return sign + _integer_digits(rounded), exact
    unit = 10.0**decimals
    integer = np.floor(rounded / unit)
    fraction = rounded - integer * unit
    point = ord(".")
    if decimals <= 4:  # "." and the last ``decimals`` of four zero-padded digits
        digits = _DIGITS[fraction.astype(np.intp)] >> (8 * (4 - decimals))
        decimal_part: list[Segment] = [(decimals + 1, point | digits << 8)]
    else:
        high = np.floor(fraction / 10_000.0)
        decimal_part = [(decimals - 3, point | _DIGITS[high.astype(np.intp)] >> (8 * (8 - decimals)) << 8),
                        (4, _DIGITS[(fraction - high * 10_000.0).astype(np.intp)])]
    return sign + _integer_digits(integer) + decimal_part, exact


def _sign(negative: np.ndarray) -> list[Segment]:
    """A "-" byte where ``negative`` (filler elsewhere); no segment at all if none is."""
    return [(1, negative.astype(np.uint64) * np.uint64(ord("-")))] if negative.any() else []


def _integer_digits(number: np.ndarray) -> list[Segment]:
    """The decimal digits of integer-valued floats in 0..2**50, without leading zeros, as
    four-digit groups, most significant first, the leading one only as wide as the largest
    number needs. Division by 10**4 is exact here (see _fixed_segments)."""
    top = float(number.max())
    groups = [number]  # groups[g] is number // 10**(4 g)
    while top >= 10_000.0:
        groups.append(np.floor(groups[-1] / 10_000.0))
        top = float(np.floor(top / 10_000.0))
    width = len(str(int(top)))  # of the leading group: its first 4 - width bytes are filler
    segments: list[Segment] = []
    for g in range(len(groups) - 1, -1, -1):
        above = groups[g]
        skip = 10_000.0 if g == 0 else 20_000.0  # stripped digits; for g > 0, 0 is all filler
        if g == len(groups) - 1:
            segments.append((width, _DIGITS[(above + skip).astype(np.intp)] >> (8 * (4 - width))))
        else:
            own = above - groups[g + 1] * 10_000.0
            segments.append((4, _DIGITS[np.where(above >= 10_000.0, own, above + skip).astype(np.intp)]))
    return segments


class _TextColumn:
    """A 1-d array of strings, each distinct value encoded once."""

    def __init__(self, distinct: list[str], codes: np.ndarray, words: np.ndarray, size: int) -> None:
        self.distinct, self.codes, self.words = distinct, codes, words
        self.size = codes.size
        self.sizes = [min(8, size - 8 * j) for j in range(words.shape[1])]
        self.constant = [(s, int(w)) for s, w in zip(self.sizes, words[0])] if len(distinct) == 1 else None

    @staticmethod
    def of(column: np.ndarray, csv_safe: bool) -> _TextColumn | None:
        """``str(v)`` is the value itself only for exact ``str`` objects (a numpy str array
        gives those), so an object array holding anything else takes the plain path; so does
        a value with a NUL byte (the filler), one that UTF-8 cannot encode, and, with
        ``csv_safe``, one that holds a comma, quote or line break (the plain path raises)."""
        if column.ndim != 1:
            return None
        n = column.size
        if n == 0:
            return _TextColumn([], np.zeros(0, dtype=np.intp), np.zeros((0, 0), dtype=np.uint64), 0)
        if column.dtype.kind != "U" and (
            column.dtype != object or list(map(type, column.tolist())).count(str) != n
        ):
            return None
        starts = np.ones(n, dtype=bool)  # runs of equal values: a patient's name repeats for each minute
        np.not_equal(column[1:], column[:-1], out=starts[1:])
        starts = np.flatnonzero(starts)
        index: dict[str, int] = {}
        run_codes = [index.setdefault(v, len(index)) for v in column[starts].tolist()]
        distinct = list(index)
        if csv_safe and any(any(ch in v for ch in ',"\r\n') for v in distinct):
            return None
        try:
            encoded = [v.encode("utf-8") for v in distinct]
        except UnicodeEncodeError:
            return None
        joined = b"".join(encoded)
        if b"\0" in joined:
            return None
        lengths = np.fromiter(map(len, encoded), dtype=np.int64, count=len(encoded))
        size = int(lengths.max())
        table = np.zeros((len(encoded), -(-size // 8) * 8), dtype=np.uint8)
        if joined:
            ends = np.cumsum(lengths)
            rows = np.repeat(np.arange(len(encoded)), lengths)
            places = np.arange(ends[-1]) - np.repeat(ends - lengths, lengths)
            table[rows, places] = np.frombuffer(joined, dtype=np.uint8)
        codes = np.repeat(np.asarray(run_codes, dtype=np.intp), np.diff(np.append(starts, n)))
        return _TextColumn(distinct, codes, table.view("<u8"), size)

    def cell(self, row: int) -> str:
        return self.distinct[self.codes[row]]

    def segments(self, start: int, stop: int) -> tuple[list[Segment], None]:
        if self.constant is not None:
            return self.constant, None
        codes = self.codes[start:stop]
        return [(s, self.words[:, j][codes]) for j, s in enumerate(self.sizes)], None
