"""The memory of past returns, persisted in SQLite (WAL, synchronous=FULL).

Each record is one executed return: what the robot perceived at the hitting plane (P_rein,
and any spin estimate), the target, the outgoing velocity it commanded, where the ball
actually landed, and the RESIDUAL of the nominal model for that command: the observed
landing point minus the nominal model's landing point for the velocity actually sent.
Without compensation the residual is the paper's landing error dP = P_actual - P_d; with
compensation it stays the error of the model, so records made while learning is on remain
valid (the paper could only use data gathered without compensation).

`add` returns only after the transaction is on disk: a record reported as stored survives a
crash of the process or of the machine.

A record that cannot be written (SQLITE_FULL "database or disk is full", SQLITE_IOERR, any
sqlite3 error) is learned from all the same and waits in a bounded queue of unwritten records:
each `add` and each `write_pending` (the service's timer) writes the oldest of them, in order,
at most WRITE_CHUNK in one transaction, so a disk that gets space back takes them up first and
a long queue never stalls a plan for long. Beyond `pending_max` the oldest are dropped: counted
in `lost` and logged once per episode (from the first failed write to the queue's emptying);
`close` writes what it can and counts and logs the rest as lost.
"""

from __future__ import annotations

import logging
import os
import sqlite3
import time
from collections import deque
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path

import numpy as np

log = logging.getLogger("ttbot.strategy.memory")

COLUMNS = (
    "t",
    "p_x",
    "p_z",
    "v_x",
    "v_y",
    "v_z",
    "w_x",
    "w_y",
    "w_z",
    "target_x",
    "target_y",
    "v_out_x",
    "v_out_y",
    "v_out_z",
    "dv_x",
    "dv_y",
    "dv_z",
    "landed_x",
    "landed_y",
    "residual_x",
    "residual_y",
    "level_x",
    "level_y",
)
PENDING_MAX = 10_000  # unwritten records kept while the disk is full (~2 MB): hours of play
WRITE_CHUNK = 256  # unwritten records written in one transaction (one fsync, a few ms)
SCHEMA = "CREATE TABLE IF NOT EXISTS returns (id INTEGER PRIMARY KEY, {})".format(
    ", ".join(c + " REAL NOT NULL" for c in COLUMNS)
)


@dataclass(frozen=True)
class ReturnRecord:
    """One executed return (world frame, SI)."""

    t: float  # time of the hit [s]
    p_rein: np.ndarray  # perceived ball at the hitting plane: p (3) [m]
    v_rein: np.ndarray  # perceived velocity (3) [m/s]
    w_rein: np.ndarray  # spin estimate (3) [rad/s], zeros if none
    target_xy: np.ndarray  # designated landing point (2) [m]
    v_out: np.ndarray  # outgoing velocity commanded (3) [m/s]
    dv_out: np.ndarray  # the learned correction included in v_out (3) [m/s]
    landed_xy: np.ndarray  # observed landing point (2) [m]
    residual_xy: np.ndarray  # observed minus nominal landing for v_out (2) [m]
    # the learner's level when the record was learned (2) [m]: the memory holds residual - level
    level_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def row(self) -> tuple[float, ...]:
        return (
            self.t,
            self.p_rein[0],
            self.p_rein[2],
            *self.v_rein,
            *self.w_rein,
            *self.target_xy,
            *self.v_out,
            *self.dv_out,
            *self.landed_xy,
            *self.residual_xy,
            *self.level_xy,
        )


@dataclass(frozen=True)
class RecordBounds:
    """What a record must be to be learned from: a landing on the far half of the table, a
    residual the model can have, a ball the cameras can see (world frame, SI)."""

    half_length_m: float  # the table's (its far half is 0 < y <= half_length_m)
    half_width_m: float
    margin_m: float  # a landing estimate may be this far past a line
    max_residual_m: float
    max_speed_mps: float  # of the ball in and out, and of the correction
    max_spin_radps: float

    def usable(self, rows: np.ndarray) -> np.ndarray:
        """Which rows (n, len(COLUMNS)) to learn from."""
        rows = np.asarray(rows, float).reshape(-1, len(COLUMNS))
        col = {name: rows[:, i] for i, name in enumerate(COLUMNS)}
        with np.errstate(over="ignore", invalid="ignore"):
            ok = np.all(np.isfinite(rows), axis=1)
            ok &= (col["landed_y"] > 0.0) & (col["landed_y"] <= self.half_length_m + self.margin_m)
            ok &= np.abs(col["landed_x"]) <= self.half_width_m + self.margin_m
            for a in "xy":
                ok &= (np.abs(col[f"residual_{a}"]) <= self.max_residual_m) & (
                    np.abs(col[f"level_{a}"]) <= self.max_residual_m
                )
            ok &= (np.abs(col["target_x"]) <= self.half_width_m) & (np.abs(col["target_y"]) <= self.half_length_m)
            for group, largest in (
                ("v", self.max_speed_mps),
                ("v_out", self.max_speed_mps),
                ("dv", self.max_speed_mps),
            ):
                ok &= np.sqrt(sum(np.square(col[f"{group}_{a}"]) for a in "xyz")) <= largest
            ok &= np.sqrt(sum(np.square(col[f"w_{a}"]) for a in "xyz")) <= self.max_spin_radps
        return ok


class Memory:
    """The records, in SQLite at `path` (":memory:" for a throwaway memory) and in arrays.

    Never fatal: a file that cannot be read is set aside (renamed `<file>.unreadable-<time>`,
    its readable records carried over into a fresh file); stored records that cannot be used
    (outside `bounds`, non-finite) are skipped and counted; a record that cannot be written (disk
    full) is kept in memory, learned from, and queued for writing (at most pending_max)."""

    def __init__(self, path: str | Path, bounds: RecordBounds | None = None, pending_max: int = PENDING_MAX) -> None:
        self.path = str(path)
        self.bounds = bounds
        self.pending_max = pending_max
        self.skipped = 0  # stored records that cannot be used
        self.refused = 0  # records offered to add that cannot be used
        self.written = 0  # records this process wrote to disk
        self.write_errors = 0  # transactions that failed (disk full, I/O error)
        self.lost = 0  # learned records dropped unwritten (the queue was full, or the disk at close)
        self.set_aside = ""  # where an unreadable file was moved
        self._unwritten: deque[tuple[float, ...]] = deque()  # learned from, not yet on disk, oldest first
        self._write_error = ""  # the failure of this episode ("" while writes succeed)
        self._episode_lost = 0  # records dropped in this episode
        self._new_rows: list[tuple[float, ...]] = []  # added, not yet in self._rows
        try:
            self._db, rows = self._open(self.path)
        except (sqlite3.Error, OSError) as err:
            rows = self._set_aside(err)
        self._rows = self._usable(np.array(rows, float).reshape(-1, len(COLUMNS)))

    @staticmethod
    def _open(path: str) -> tuple[sqlite3.Connection, list]:
        if path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        db = sqlite3.connect(path, isolation_level=None)
        try:
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("PRAGMA synchronous=FULL")
            db.execute(SCHEMA)
            for name in set(COLUMNS) - _stored_columns(db):  # a file from before the column: its records had none
                db.execute(f"ALTER TABLE returns ADD COLUMN {name} REAL NOT NULL DEFAULT 0.0")
            return db, db.execute(f"SELECT {', '.join(COLUMNS)} FROM returns ORDER BY id").fetchall()
        except sqlite3.Error:
            db.close()
            raise

    def _set_aside(self, err: Exception) -> list:
        """Move the unreadable file (and its WAL) aside, start a fresh one with what could be read."""
        rows = _readable_rows(self.path)
        aside = f"{self.path}.unreadable-{time.strftime('%Y%m%d-%H%M%S')}"
        try:
            if not os.path.isfile(self.path):
                raise OSError(f"{self.path} is not a file")
            for suffix in ("", "-wal", "-shm"):
                if os.path.exists(self.path + suffix):
                    os.replace(self.path + suffix, aside + suffix)
            self._db, _ = self._open(self.path)
            self.set_aside = aside
            log.error(
                f"learning memory {self.path} is unreadable ({err}): moved to {aside}; "
                f"{len(rows)} readable records carried over into a fresh memory"
            )
            self._unwritten.extend(rows)  # bounded at the next add, once a write has failed
            self._write_all()
        except (sqlite3.Error, OSError) as again:
            self._db, _ = self._open(":memory:")
            log.error(
                f"learning memory {self.path} is unreadable ({err}) and cannot be replaced ({again}): "
                f"playing on {len(rows)} readable records, nothing learned is kept"
            )
        return rows

    def _usable(self, rows: np.ndarray) -> np.ndarray:
        ok = np.all(np.isfinite(rows), axis=1) if self.bounds is None else self.bounds.usable(rows)
        if not ok.all():
            self.skipped += int((~ok).sum())
            log.warning(f"learning memory {self.path}: {self.skipped} stored records cannot be used, skipped")
        return rows[ok]

    def usable(self, record: ReturnRecord) -> bool:
        row = np.array([record.row()], float)
        return bool(np.all(np.isfinite(row)) if self.bounds is None else self.bounds.usable(row)[0])

    def add(self, record: ReturnRecord) -> int | None:
        """Store one record: its id once it is durable; None if it cannot be used (not stored)
        or cannot be written now (learned from, queued: written later)."""
        if not self.usable(record):
            self.refused += 1
            return None
        row = tuple(float(x) for x in record.row())
        self._new_rows.append(row)
        self._queue(row)
        last = self._write_oldest()
        return None if self._unwritten else last

    def write_pending(self) -> None:
        """Write the oldest unwritten records (a timer's retry while the disk is full)."""
        if self._unwritten:
            self._write_oldest()

    @property
    def unsaved(self) -> int:
        """Records learned from but not on disk (the disk was full), waiting to be written."""
        return len(self._unwritten)

    def _queue(self, row: tuple[float, ...]) -> None:
        """Append a row to the unwritten ones; beyond pending_max the oldest are dropped (lost)."""
        self._unwritten.append(row)
        drop = len(self._unwritten) - self.pending_max
        if drop <= 0:
            return
        for _ in range(drop):
            self._unwritten.popleft()
        self.lost += drop
        if not self._episode_lost:
            log.error(
                f"learning memory {self.path}: still cannot write ({self._write_error}); more than "
                f"{self.pending_max} records waiting, the oldest are dropped unwritten (learned from until "
                "the service stops; counted in memory_lost)"
            )
        self._episode_lost += drop

    def _write_oldest(self) -> int | None:
        """Write the oldest WRITE_CHUNK unwritten records in one transaction: the last one's id, or
        None if none were written (they stay queued)."""
        if not self._unwritten:
            return None
        rows = list(islice(self._unwritten, WRITE_CHUNK))
        insert = f"INSERT INTO returns ({', '.join(COLUMNS)}) VALUES ({', '.join('?' * len(COLUMNS))})"
        try:
            with self._db:
                self._db.execute("BEGIN")
                for row in rows:
                    cur = self._db.execute(insert, row)
        except sqlite3.Error as err:
            self.write_errors += 1
            if not self._write_error:
                log.error(f"learning memory {self.path}: cannot write ({err}); playing on, records kept until it can")
            self._write_error = str(err)
            return None
        for _ in rows:
            self._unwritten.popleft()
        self.written += len(rows)
        if self._write_error and not self._unwritten:
            log.info(
                f"learning memory {self.path}: writing again, every waiting record stored"
                + (f", {self._episode_lost} dropped while it could not" if self._episode_lost else "")
            )
            self._write_error, self._episode_lost = "", 0
        return int(cur.lastrowid)

    def _write_all(self) -> None:
        """Write every unwritten record, or as many as the disk takes."""
        while self._unwritten and self._write_oldest() is not None:
            pass

    @property
    def table(self) -> np.ndarray:
        """All records as an (n, len(COLUMNS)) array, in insertion order."""
        if self._new_rows:
            self._rows = np.vstack([self._rows, np.array(self._new_rows, float)])
            self._new_rows.clear()
        return self._rows

    def column(self, *names: str) -> np.ndarray:
        idx = [COLUMNS.index(n) for n in names]
        return self.table[:, idx]

    def __len__(self) -> int:
        return len(self._rows) + len(self._new_rows)

    def close(self) -> None:
        """Write what is waiting, if the disk takes it; what it does not take is lost (counted, logged)."""
        self._write_all()
        if self._unwritten:
            self.lost += len(self._unwritten)
            log.error(
                f"learning memory {self.path}: {len(self._unwritten)} learned records lost, the disk never took "
                f"them ({self._write_error}); {self.lost} in all this run"
            )
            self._unwritten.clear()
        self._db.close()


def _readable_rows(path: str) -> list:
    """The records of an unreadable memory that can still be read, in id order (none if it is not
    a database at all): read in batches, up to the first batch that fails."""
    rows: list = []
    try:
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    except sqlite3.Error:
        return rows
    try:
        stored = _stored_columns(db)
        select = ", ".join(c if c in stored else "0.0" for c in COLUMNS)  # columns added since: 0
        last = -1
        while True:
            batch = db.execute(
                f"SELECT id, {select} FROM returns WHERE id > ? ORDER BY id LIMIT 256", (last,)
            ).fetchall()
            if not batch:
                break
            rows += [r[1:] for r in batch]
            last = batch[-1][0]
    except sqlite3.Error:
        pass
    finally:
        db.close()
    return rows


def _stored_columns(db: sqlite3.Connection) -> set[str]:
    """The columns of the returns table in db (none if it has none)."""
    return {row[1] for row in db.execute("PRAGMA table_info(returns)")}
