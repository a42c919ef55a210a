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
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.errors import DeviceError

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
)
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
        )


class Memory:
    """The records, in SQLite at `path` (":memory:" for a throwaway memory) and in arrays."""

    def __init__(self, path: str | Path) -> None:
        self.path = str(path)
        try:
            if self.path != ":memory:":
                Path(self.path).parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.execute(SCHEMA)
            rows = self._db.execute(f"SELECT {', '.join(COLUMNS)} FROM returns ORDER BY id").fetchall()
        except sqlite3.Error as err:
            raise DeviceError(f"learning memory {self.path}: {err}") from None
        self._rows = np.array(rows, float).reshape(-1, len(COLUMNS))
        self._pending: list[tuple[float, ...]] = []

    def add(self, record: ReturnRecord) -> int:
        """Store one record; returns its id once it is durable."""
        row = tuple(float(x) for x in record.row())
        if not np.all(np.isfinite(row)):
            raise ValueError("a return record must be finite")
        cur = self._db.execute(
            f"INSERT INTO returns ({', '.join(COLUMNS)}) VALUES ({', '.join('?' * len(COLUMNS))})", row
        )
        self._pending.append(row)
        return int(cur.lastrowid)

    @property
    def table(self) -> np.ndarray:
        """All records as an (n, len(COLUMNS)) array, in insertion order."""
        if self._pending:
            self._rows = np.vstack([self._rows, np.array(self._pending, float)])
            self._pending.clear()
        return self._rows

    def column(self, *names: str) -> np.ndarray:
        idx = [COLUMNS.index(n) for n in names]
        return self.table[:, idx]

    def __len__(self) -> int:
        return len(self._rows) + len(self._pending)

    def close(self) -> None:
        self._db.close()
