"""Numeric text tables (CSV, whitespace-separated) with located errors."""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from egograph.io.importers import ImportFileError

log = logging.getLogger(__name__)

_NUMBER = re.compile(r"^[\s+-]*(\d|\.\d|nan|inf)", re.IGNORECASE)


@dataclass(frozen=True)
class Table:
    """Rows of numbers read from ``path``: ``columns`` their header names
    (lowercase, stripped; None where the file has no header), ``values`` (N, C)
    in ``np.longdouble``, so that a time in epoch seconds or nanoseconds
    (1.7e9 s, 1.7e18 ns) keeps its last digit, which float64 would round to
    about 250 ns; :meth:`floats` gives the other columns as float64."""

    path: Path
    columns: tuple[str, ...] | None
    values: np.ndarray

    def column(self, name: str) -> np.ndarray:
        assert self.columns is not None
        return self.values[:, self.columns.index(name)]

    def floats(self, columns: list[int] | slice) -> np.ndarray:
        return as_float(self.values[:, columns])


def as_float(a: np.ndarray) -> np.ndarray:
    """``a`` as float64; a value beyond its range becomes inf (a non-finite row, dropped and logged)."""
    with np.errstate(over="ignore"):
        return np.asarray(a).astype(float)


def read_table(path: str | Path, *, delimiter: str | None = ",", comment: tuple[str, ...] = ("#", "//")) -> Table:
    """A table of numbers: comment lines (starting with one of ``comment``) and blank lines skipped,
    an optional first header line (any field not a number), then rows of the
    same width. ``delimiter`` None splits on whitespace (TUM).

    Raises:
        ImportFileError: no such file, no rows, a row of another width or a
            field that is not a number (naming the line).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ImportFileError(f"{path}: no such file") from None
    except UnicodeDecodeError as exc:
        raise ImportFileError(f"{path}: not UTF-8 text ({exc})") from None
    header: tuple[str, ...] | None = None
    rows: list[np.ndarray] = []
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith(comment):
            continue
        fields = [f.strip() for f in (stripped.split(delimiter) if delimiter else stripped.split())]
        if header is None and not rows and not all(_NUMBER.match(f) for f in fields):
            header = tuple(f.lower() for f in fields)
            continue
        width = len(header) if header is not None else (len(rows[0]) if rows else len(fields))
        if len(fields) != width:
            raise ImportFileError(f"{path}: line {number}: {len(fields)} fields, expected {width}")
        try:
            rows.append(np.array(fields, dtype=np.longdouble))
        except ValueError:
            raise ImportFileError(f"{path}: line {number}: a field is not a number: {stripped[:80]!r}") from None
    if not rows:
        raise ImportFileError(f"{path}: no rows of numbers")
    return Table(path, header, np.stack(rows))


def stamps_ns(path: Path, times: np.ndarray, scale_to_ns: float) -> np.ndarray:
    """int64 ns stamps from ``times`` (float or longdouble) in some unit;
    strictly increasing, or ImportFileError naming the first row that is not."""
    times = np.asarray(times, dtype=np.longdouble)
    if not np.all(np.isfinite(times)):
        raise ImportFileError(f"{path}: row {int(np.flatnonzero(~np.isfinite(times))[0]) + 1}: time is not finite")
    ns = np.round(times * np.longdouble(scale_to_ns))
    if np.any(np.abs(ns) > np.iinfo(np.int64).max / 2):
        raise ImportFileError(f"{path}: times beyond the int64 nanosecond range (wrong time unit?)")
    ns = ns.astype(np.int64)
    bad = np.flatnonzero(np.diff(ns) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise ImportFileError(f"{path}: row {k + 1}: time {times[k]} is not after the previous row's {times[k - 1]} "
                              "(stamps must increase strictly)")
    return ns


def drop_nonfinite_rows(path: Path, values: np.ndarray, what: str) -> np.ndarray:
    """Rows of ``values`` whose entries are all finite; the dropped ones are
    logged (a real device writes NaN for samples it lost)."""
    ok = np.all(np.isfinite(values), axis=1)
    if not np.all(ok):
        log.warning("%s: %d of %d %s rows hold NaN or inf and are dropped", path, int((~ok).sum()), len(ok), what)
    if not np.any(ok):
        raise ImportFileError(f"{path}: every {what} row holds NaN or inf")
    return ok
