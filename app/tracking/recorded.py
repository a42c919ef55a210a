"""Recorded ball positions from CSV files: reading, checking, and the data sets' split.

A file holds one header naming the columns t (or Timestamp), x, y, z (s, m, world frame; case
does not matter, other columns are ignored) and one observation per row. Rows that cannot be
an observation are skipped and counted by reason, never fatal: a short or non-numeric row
("malformed"), NaN or infinity ("not_finite"), a position outside the room or a time beyond
a day ("out_of_range"), a time not after the last kept row's ("time_backwards"). A file that
cannot be read at all (missing, a folder, not text, no header) is one ConfigError.

Rows are read in chunks, so a file of any length is followed in bounded memory.
"""

from __future__ import annotations

import csv
import itertools
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ttbot.errors import ConfigError

TIME_NAMES = ("t", "timestamp", "time")
ROOM_M = 20.0  # |x|, |y|, |z| beyond this is not a ball in the room [m]
MAX_TIME_S = 1e10  # |t| beyond this is not a timestamp (seconds since 1970 are 1.8e9) [s]
CHUNK_ROWS = 65536


@dataclass
class RowCounts:
    """What a read kept and what it skipped, by reason."""

    kept: int = 0
    skipped: Counter = field(default_factory=Counter)

    def count(self, reason: str, n: int) -> None:
        if n:
            self.skipped[reason] += n

    def describe(self) -> str:
        parts = [f"{n} {reason.replace('_', ' ')}" for reason, n in sorted(self.skipped.items())]
        return f"{self.kept} rows kept" + (f", skipped: {', '.join(parts)}" if parts else "")


def _columns(path: Path, header: list[str]) -> tuple[int, int, int, int]:
    names = [h.strip().lower() for h in header]
    time = next((names.index(n) for n in TIME_NAMES if n in names), None)
    if time is None or not {"x", "y", "z"} <= set(names):
        raise ConfigError(str(path), "header", "columns t (or Timestamp), x, y, z", ",".join(header) or "nothing")
    return time, names.index("x"), names.index("y"), names.index("z")


def read_chunks(path: Path, counts: RowCounts, chunk_rows: int | None = None) -> Iterator[np.ndarray]:
    """The file's usable rows as arrays (n, 4) of t, x, y, z, at most chunk_rows (CHUNK_ROWS)
    at a time, in file order, times strictly increasing; `counts` is filled in as it goes."""
    path = Path(path)
    chunk_rows = chunk_rows or CHUNK_ROWS
    try:
        fh = open(path, newline="", encoding="utf-8")  # noqa: SIM115 (closed by the with below)
    except FileNotFoundError:
        raise ConfigError(str(path), "file", "an existing CSV file", "no such file") from None
    except IsADirectoryError:
        raise ConfigError(str(path), "file", "a CSV file", "a folder") from None
    except OSError as err:
        raise ConfigError(str(path), "file", "a readable CSV file", err.strerror or str(err)) from None
    with fh:
        try:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                raise ConfigError(str(path), "header", "columns t (or Timestamp), x, y, z", "an empty file")
            cols = _columns(path, header)
            width = max(cols) + 1
            last_t = -np.inf
            while True:
                block = list(itertools.islice(reader, chunk_rows))
                if not block:
                    return
                rows = _parse(block, cols, width, counts)
                rows, last_t = _increasing(rows, last_t, counts)
                counts.kept += len(rows)
                if len(rows):
                    yield rows
        except UnicodeDecodeError:
            raise ConfigError(str(path), "file", "a text (UTF-8) CSV file", "binary data") from None
        except csv.Error as err:
            raise ConfigError(str(path), f"line {reader.line_num}", "CSV text", str(err)) from None


def _parse(block: list[list[str]], cols: tuple[int, ...], width: int, counts: RowCounts) -> np.ndarray:
    out = np.empty((len(block), 4))
    keep = np.zeros(len(block), bool)
    malformed = 0
    for k, row in enumerate(block):
        if not row:  # a blank line is no row at all
            continue
        if len(row) < width:
            malformed += 1
            continue
        try:
            out[k] = [float(row[c]) for c in cols]
        except ValueError:
            malformed += 1
            continue
        keep[k] = True
    rows = out[keep]
    finite = np.isfinite(rows).all(axis=1)
    rows_in = finite & (np.abs(np.where(finite[:, None], rows, 0.0)[:, 1:4]) <= ROOM_M).all(axis=1)
    rows_in &= np.abs(np.where(finite, rows[:, 0], 0.0)) <= MAX_TIME_S
    counts.count("malformed", malformed)
    counts.count("not_finite", int(np.count_nonzero(~finite)))
    counts.count("out_of_range", int(np.count_nonzero(finite & ~rows_in)))
    return rows[rows_in]


def _increasing(rows: np.ndarray, last_t: float, counts: RowCounts) -> tuple[np.ndarray, float]:
    """The rows whose time is after every row before them. (A skipped row's time is below the
    running maximum, so the maximum over all earlier rows is the one over the kept rows.)"""
    if not len(rows):
        return rows, last_t
    before = np.maximum.accumulate(np.concatenate([[last_t], rows[:-1, 0]]))
    keep = rows[:, 0] > before
    counts.count("time_backwards", int(np.count_nonzero(~keep)))
    return rows[keep], float(max(before[-1], rows[-1, 0]))


def read_rows(path: Path, counts: RowCounts | None = None) -> np.ndarray:
    """All usable rows of a file (n, 4): t, x, y, z."""
    counts = RowCounts() if counts is None else counts
    chunks = list(read_chunks(path, counts))
    return np.concatenate(chunks) if chunks else np.empty((0, 4))


@dataclass(frozen=True)
class Recorded:
    """One recorded flight, mirrored if needed so that it flies towards -y (the robot)."""

    name: str
    t: np.ndarray  # (n,) s, from 0
    p: np.ndarray  # (n, 3) m
    spin: np.ndarray | None = None  # measured spin [rad/s] (spindoe's spins.csv), mirrored with p


MIRROR = np.array([-1.0, -1.0, 1.0])  # a half turn about z: x -> -x, y -> -y


def as_flight(name: str, rows: np.ndarray, spin: np.ndarray | None = None) -> Recorded:
    t, p = rows[:, 0], rows[:, 1:4]
    if p[-1, 1] > p[0, 1]:  # flying towards +y: turn the set-up so that it comes to the robot
        p = p * MIRROR
        spin = None if spin is None else spin * MIRROR
    return Recorded(name, t - t[0], p, spin)


FLIGHT_GAP_S = 0.1  # a recording unseen this long has ended one flight [s]
MAX_FLIGHT_ROWS = 20_000  # a flight is seconds long: a longer stretch without a gap is cut here


def read_flights(
    path: Path, counts: RowCounts, spin: np.ndarray | None = None, min_rows: int = 10
) -> Iterator[Recorded]:
    """The flights of a recording: its rows cut at gaps longer than FLIGHT_GAP_S (a file of one
    flight is one), each of min_rows rows or more, in bounded memory. The pieces of a file of
    several are named file#1, file#2, ..."""
    name = Path(path).name
    carry = np.empty((0, 4))
    pieces = 0

    def piece(rows: np.ndarray) -> Recorded | None:
        nonlocal pieces
        if len(rows) < min_rows:
            counts.count("short_flight", len(rows))
            return None
        pieces += 1
        return as_flight(f"{name}#{pieces}", rows, spin)

    for chunk in read_chunks(path, counts):
        rows = np.concatenate([carry, chunk]) if len(carry) else chunk
        cuts = [0, *(np.flatnonzero(np.diff(rows[:, 0]) > FLIGHT_GAP_S) + 1).tolist()]
        for a, b in itertools.pairwise(cuts):
            if (f := piece(rows[a:b])) is not None:
                yield f
        carry = rows[cuts[-1] :]
        while len(carry) > MAX_FLIGHT_ROWS:
            if (f := piece(carry[:MAX_FLIGHT_ROWS])) is not None:
                yield f
            carry = carry[MAX_FLIGHT_ROWS:]
    last = piece(carry) if len(carry) else None
    if last is not None:
        yield last if pieces > 1 else replace(last, name=name)


def load_flight(path: Path, spin: np.ndarray | None = None, min_rows: int = 2) -> Recorded:
    rows = read_rows(path)
    if len(rows) < min_rows:
        raise ConfigError(str(path), "rows", f"at least {min_rows} usable rows", len(rows))
    return as_flight(Path(path).name, rows, spin)


def read_spins(path: Path) -> dict[str, np.ndarray]:
    """file name -> measured spin vector [rad/s] from a CSV file,wx,wy,wz (spindoe's spins.csv)."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            out = {}
            for row in csv.DictReader(fh):
                w = np.array([float(row[k]) for k in ("wx", "wy", "wz")])
                if np.isfinite(w).all():
                    out[row["file"]] = w
            return out
    except (OSError, KeyError, ValueError, TypeError, UnicodeDecodeError) as err:
        raise ConfigError(str(path), "file", "a CSV file,wx,wy,wz of spins", str(err)) from None


@dataclass(frozen=True)
class DataSet:
    """A folder of recorded flights and what could not be used of it."""

    name: str
    flights: list[Recorded]
    unusable: dict[str, str]  # file -> why

    def halves(self) -> tuple[list[Recorded], list[Recorded]]:
        """(fitting, held-out): the flights in file-name order, alternately. Constants and
        settings are chosen on the first; the second is only reported on."""
        return self.flights[0::2], self.flights[1::2]


def load_set(folder: Path, min_rows: int = 10) -> DataSet:
    """Every CSV file of a folder but spins.csv, with the measured spins if the folder has them."""
    folder = Path(folder)
    spins = read_spins(folder / "spins.csv") if (folder / "spins.csv").is_file() else {}
    flights, unusable = [], {}
    for path in sorted(folder.glob("*.csv")):
        if path.name == "spins.csv":
            continue
        try:
            flights.append(load_flight(path, spins.get(path.name), min_rows))
        except ConfigError as err:
            unusable[path.name] = str(err)
    return DataSet(folder.name, flights, unusable)
