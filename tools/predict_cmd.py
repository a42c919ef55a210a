"""`ttbot predict`: the online tracker over recorded positions, a prediction per row."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from app.config import Config
from app.errors import ConfigError
from app.tracking.filter import BallTracker
from app.tracking.hitting import predict_hit

COLUMNS = ("t", "x", "y", "z")


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("predict", parents=[common], help="predict hitting-plane crossings from recorded positions")
    p.add_argument(
        "--input",
        type=Path,
        nargs="+",
        required=True,
        metavar="FILE",
        help="CSV with a header t,x,y,z (s, m, world frame; the ball flies towards -y)",
    )
    p.add_argument("--plane-y", type=float, help="hitting plane y [m] (default: hitting.plane_y_m)")
    p.add_argument("--json", action="store_true", help="one JSON line per row")
    return {"predict": run}


def read_rows(path: Path) -> np.ndarray:
    """Rows (t, x, y, z) sorted by time; one ConfigError for a missing or malformed file."""
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or not set(COLUMNS) <= set(reader.fieldnames):
                raise ConfigError(str(path), "", "a header t,x,y,z", ",".join(reader.fieldnames or []) or "nothing")
            rows = np.array([[float(r[c]) for c in COLUMNS] for r in reader], float).reshape(-1, 4)
    except FileNotFoundError:
        raise ConfigError(str(path), "", "an existing CSV file", "no such file") from None
    except ValueError as err:
        raise ConfigError(str(path), "", "numbers in every row", str(err)) from None
    if not np.isfinite(rows).all():
        raise ConfigError(str(path), "", "finite numbers", "nan or inf")
    return rows[np.argsort(rows[:, 0], kind="stable")]


def run(args: argparse.Namespace, cfg: Config) -> int:
    plane = cfg.hitting.plane_y_m if args.plane_y is None else args.plane_y
    for path in args.input:
        tracker = BallTracker(cfg.physics, cfg.tracker)
        for t, x, y, z in read_rows(path):
            tracker.update(float(t), np.array([x, y, z]))
            pred = predict_hit(tracker, plane, cfg.hitting.bounces_allowed)
            row = {"file": str(path), "t": float(t), "t_hit": None, "hit": None, "v": None}
            if pred is not None:
                row.update(t_hit=pred.t_hit, hit=pred.p_hit.tolist(), v=pred.v_in.tolist())
            if args.json:
                print(json.dumps(row))
            elif pred is not None:
                print(
                    f"{path.name} t={t:.4f}s: crossing y={plane:.2f} at t={pred.t_hit:.4f}s "
                    f"({pred.p_hit[0]:+.3f}, {pred.p_hit[2]:.3f}) m, v=({pred.v_in[0]:+.2f}, "
                    f"{pred.v_in[1]:+.2f}, {pred.v_in[2]:+.2f}) m/s"
                )
            else:
                print(f"{path.name} t={t:.4f}s: no prediction yet")
    return 0
