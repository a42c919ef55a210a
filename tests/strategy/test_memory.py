"""The SQLite memory: durable records, WAL, and nothing lost when the writer is killed."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
from dataclasses import replace

import numpy as np
import pytest

from ttbot.strategy.memory import COLUMNS, Memory, ReturnRecord


def record(i: int) -> ReturnRecord:
    return ReturnRecord(
        t=float(i),
        p_rein=np.array([0.1, -1.2, 0.3]),
        v_rein=np.array([0.0, -5.0, 1.0]),
        w_rein=np.zeros(3),
        target_xy=np.array([0.0, 0.45]),
        v_out=np.array([0.0, 5.0, 1.5]),
        dv_out=np.zeros(3),
        landed_xy=np.array([0.01, 0.7]),
        residual_xy=np.array([0.01, 0.25 + i * 1e-3]),
    )


def test_records_survive_closing_and_reopening(tmp_path):
    path = tmp_path / "m.sqlite"
    memory = Memory(path)
    ids = [memory.add(record(i)) for i in range(5)]
    memory.close()
    again = Memory(path)
    assert len(again) == 5 and ids == [1, 2, 3, 4, 5]
    assert again.column("residual_y")[:, 0] == pytest.approx([0.25 + i * 1e-3 for i in range(5)])
    assert sqlite3.connect(path).execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_a_non_finite_record_is_refused(tmp_path):
    memory = Memory(tmp_path / "m.sqlite")
    bad = record(0)
    assert memory.add(ReturnRecord(**{**bad.__dict__, "residual_xy": np.array([np.nan, 0.0])})) is None
    assert len(memory) == 0 and memory.refused == 1


WRITER = textwrap.dedent(
    """
    import sys
    import numpy as np
    from tests.strategy.test_memory import record
    from ttbot.strategy.memory import Memory
    memory = Memory(sys.argv[1])
    i = 0
    while True:
        rid = memory.add(record(i))
        print(rid, flush=True)
        i += 1
    """
)


def test_a_killed_writer_loses_no_record_it_reported_as_stored(tmp_path):
    path = tmp_path / "m.sqlite"
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True, env=env)
    reported = []
    for line in proc.stdout:
        reported.append(int(line))
        if len(reported) == 200:
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait(timeout=10)
    stored = {int(r[0]) for r in sqlite3.connect(path).execute("SELECT id FROM returns")}
    assert set(reported) <= stored


def test_a_memory_written_before_the_level_columns_is_read_and_extended(tmp_path):
    """A file without level_x, level_y (older releases): its records read back with level 0, and
    new records are written with their level."""
    path = tmp_path / "old.sqlite"
    old_columns = [c for c in COLUMNS if not c.startswith("level_")]
    db = sqlite3.connect(path)
    db.execute(f"CREATE TABLE returns (id INTEGER PRIMARY KEY, {', '.join(c + ' REAL NOT NULL' for c in old_columns)})")
    row = record(0).row()[: len(old_columns)]
    db.execute(f"INSERT INTO returns ({', '.join(old_columns)}) VALUES ({', '.join('?' * len(old_columns))})", row)
    db.commit()
    db.close()
    memory = Memory(path)
    assert len(memory) == 1 and memory.column("level_x", "level_y")[0] == pytest.approx([0.0, 0.0])
    memory.add(replace(record(1), level_xy=np.array([0.01, -0.02])))
    memory.close()
    again = Memory(path)
    assert again.column("level_x", "level_y") == pytest.approx(np.array([[0.0, 0.0], [0.01, -0.02]]))
    assert again.column("residual_y")[:, 0] == pytest.approx([0.25, 0.251])
