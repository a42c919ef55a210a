"""`ttbot predict`: the online tracker over recorded positions, a prediction per row.

Rows are read in chunks (app/tracking/recorded.py: bad rows skipped and counted, a file that
cannot be read is one error line and exit status 2), fed to the tracker one by one, and the
block's crossings are then flown all at once (trajectory.cross_plane_batch, the same flight
as one prediction's). A long recording is cut into blocks at gaps longer than
tracker.max_gap_s, where the tracker starts afresh anyway, and the blocks are tracked by
worker processes side by side, their lines written in file order: the same output as one
tracker over the whole file, at the machine's cores' rate. Memory stays bounded: a few blocks
in flight at a time (a recording without such a gap for MAX_BLOCK_ROWS rows is followed by
one tracker from there on). Progress goes to stderr every PROGRESS_S seconds.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import sys
import time
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path

import numpy as np

from ttbot.errors import ConfigError
from ttbot.physics.trajectory import Stop, cross_plane_batch
from ttbot.settings import Config
from ttbot.tracking.filter import BallTracker
from ttbot.tracking.recorded import RowCounts, read_chunks

PROGRESS_S = 2.0
PLANE_Y_RANGE_M = (-3.0, 0.0)  # hitting.plane_y_m's range
MAX_BLOCK_ROWS = 262_144
MAX_WORKERS = 2


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("predict", parents=[common], help="predict hitting-plane crossings from recorded positions")
    p.add_argument(
        "--input",
        type=Path,
        nargs="+",
        required=True,
        metavar="FILE",
        help="CSV with a header t,x,y,z (or Timestamp,X,Y,Z; s, m, world frame; the ball flies towards -y)",
    )
    p.add_argument("--plane-y", type=float, help="hitting plane y [m] (default: hitting.plane_y_m)")
    p.add_argument("--json", action="store_true", help="one JSON line per row")
    return {"predict": run}


def _plane(args: argparse.Namespace, cfg: Config) -> float:
    plane = cfg.hitting.plane_y_m if args.plane_y is None else args.plane_y
    lo, hi = PLANE_Y_RANGE_M
    if not (math.isfinite(plane) and lo <= plane <= hi):
        raise ConfigError("--plane-y", "", f"a number from {lo} to {hi} m", plane)
    return plane


def _crossings(states: list, rows: list[int], plane: float, cfg: Config, remaining: int):
    """The crossings of the tracker states of `rows` allowed `remaining` more bounces."""
    p = np.array([states[i][0][0:3] for i in rows])
    v = np.array([states[i][0][3:6] for i in rows])
    w = np.array([states[i][0][6:9] for i in rows])
    return cross_plane_batch(p, v, w, 0.0, cfg.physics, Stop(plane_y=plane, bounces_allowed=remaining))


class _Progress:
    def __init__(self, path: Path) -> None:
        self.path, self.start, self.last, self.rows = path, time.monotonic(), time.monotonic(), 0

    def add(self, n: int) -> None:
        self.rows += n
        now = time.monotonic()
        if now - self.last >= PROGRESS_S:
            rate = self.rows / max(now - self.start, 1e-9)
            print(f"ttbot predict: {self.path.name}: {self.rows} rows, {rate:.0f} rows/s", file=sys.stderr, flush=True)
            self.last = now


def _blocks(path: Path, counts: RowCounts, gap_s: float) -> Iterator[tuple[np.ndarray, str]]:
    """The file's rows in blocks (rows, kind). "independent" blocks begin after a gap longer
    than gap_s: a fresh tracker follows them exactly as the running one would. Once a recording
    runs MAX_BLOCK_ROWS rows without such a gap, the rest comes as a "start" block and blocks
    that "continue" it, for one tracker in order."""
    carry = np.empty((0, 4))
    sequential = False
    for chunk in read_chunks(path, counts):
        if sequential:
            yield chunk, "continue"
            continue
        rows = np.concatenate([carry, chunk]) if len(carry) else chunk
        gaps = np.flatnonzero(np.diff(rows[:, 0]) > gap_s)
        if gaps.size:
            cut = int(gaps[-1]) + 1
            yield rows[:cut], "independent"
            carry = rows[cut:]
        else:
            carry = rows
        if len(carry) > MAX_BLOCK_ROWS:
            yield carry, "start"
            carry, sequential = np.empty((0, 4)), True
    if len(carry):
        yield carry, "continue" if sequential else "independent"


class _Job:
    """What a worker needs to track blocks of one file: set once per process."""

    cfg: Config
    plane: float
    name: str
    as_json: bool
    tracker: BallTracker


def _init(cfg: Config, plane: float, name: str, as_json: bool) -> None:
    _Job.cfg, _Job.plane, _Job.name, _Job.as_json = cfg, plane, name, as_json
    _Job.tracker = BallTracker(cfg.physics, cfg.tracker)


def _track(rows: np.ndarray, fresh: bool) -> str:
    """The output lines of a block (a fresh block with a tracker of its own)."""
    cfg, plane = _Job.cfg, _Job.plane
    if fresh:
        _Job.tracker = BallTracker(cfg.physics, cfg.tracker)
    tracker = _Job.tracker
    states: list = []
    for t, x, y, z in rows.tolist():
        tracker.update(t, np.array([x, y, z]))
        states.append((tracker.x.copy(), tracker.t, tracker.bounces) if tracker.active else None)
    hits: list = [None] * len(states)
    allowed = cfg.hitting.bounces_allowed
    for remaining in range(allowed + 1):
        idx = [i for i, s in enumerate(states) if s is not None and max(0, allowed - s[2]) == remaining]
        if idx:
            flights = _crossings(states, idx, plane, cfg, remaining)
            ok = flights.ended("plane")
            for k, i in enumerate(idx):
                if ok[k]:
                    hits[i] = (states[i][1] + float(flights.t[k]), flights.s[k])
    return _write(_Job.name, rows, hits, plane, _Job.as_json)


def _predict_file(path: Path, plane: float, cfg: Config, as_json: bool, out) -> RowCounts:
    counts = RowCounts()
    progress = _Progress(path)
    blocks = _blocks(path, counts, cfg.tracker.max_gap_s)
    _init(cfg, plane, str(path) if as_json else path.name, as_json)
    head = list(itertools.islice(blocks, 2))
    workers = min(MAX_WORKERS, os.cpu_count() or 1)
    if len(head) < 2 or workers < 2:  # a short file: not worth starting workers
        for rows, kind in itertools.chain(head, blocks):
            out.write(_track(rows, kind != "continue"))
            progress.add(len(rows))
        return counts
    with ProcessPoolExecutor(workers, initializer=_init, initargs=(cfg, plane, _Job.name, as_json)) as pool:
        pending: deque[tuple[Future, int]] = deque()
        for rows, kind in itertools.chain(head, blocks):
            if kind != "independent":  # one tracker from here on, in order, after everything before it
                while pending:
                    _drain(pending, out, progress)
                out.write(_track(rows, kind == "start"))
                progress.add(len(rows))
                continue
            pending.append((pool.submit(_track, rows, True), len(rows)))
            while len(pending) > 2 * workers:
                _drain(pending, out, progress)
        while pending:
            _drain(pending, out, progress)
    return counts


def _drain(pending: deque, out, progress: _Progress) -> None:
    future, rows = pending.popleft()
    out.write(future.result())
    progress.add(rows)


def _write(name: str, rows: np.ndarray, hits: list, plane: float, as_json: bool) -> str:
    lines = []
    for (t, *_), hit in zip(rows.tolist(), hits, strict=True):
        if as_json:
            row = {"file": name, "t": t, "t_hit": None, "hit": None, "v": None}
            if hit is not None:
                row.update(t_hit=hit[0], hit=hit[1][0:3].tolist(), v=hit[1][3:6].tolist())
            lines.append(json.dumps(row))
        elif hit is not None:
            (t_hit, s) = hit
            lines.append(
                f"{name} t={t:.4f}s: crossing y={plane:.2f} at t={t_hit:.4f}s "
                f"({s[0]:+.3f}, {s[2]:.3f}) m, v=({s[3]:+.2f}, {s[4]:+.2f}, {s[5]:+.2f}) m/s"
            )
        else:
            lines.append(f"{name} t={t:.4f}s: no prediction yet")
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace, cfg: Config) -> int:
    plane = _plane(args, cfg)
    for path in args.input:
        counts = _predict_file(path, plane, cfg, args.json, sys.stdout)
        if counts.skipped:
            print(f"ttbot predict: {path}: {counts.describe()}", file=sys.stderr)
        if counts.kept == 0:
            raise ConfigError(
                str(path), "rows", "at least one row t,x,y,z", "none usable" if counts.skipped else "none"
            )
    return 0
