"""`ttbot report SESSION.mcap --out DIR`: the session's report, one self-contained HTML page."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ttbot.errors import TtbotError
from ttbot.record import report
from ttbot.record.session import read_complete, session_files
from ttbot.settings import Config
from ttbot.strategy.designation import to_world
from ttbot.strategy.region import LandingRegion


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("report", parents=[common], help="a session's report: one HTML page with its figures")
    p.add_argument("session", type=Path, help="a recording (with the files of its recorder's restarts beside it)")
    p.add_argument("--out", type=Path, required=True, help="folder for the page (created if missing)")
    p.add_argument("--json", action="store_true", help="one JSON object on the last line")
    return {"report": run}


def table_geometry(cfg: Config) -> dict:
    """What the landing figure draws of the table (app/record/figures.py landings): the landing
    region's polygon and P_OO in world (x, y) [m], the table's width and length [m]."""
    landing, region = cfg.frames.landing, LandingRegion.of(cfg.strategy.region)
    return {
        "region_xy": np.array([to_world(landing, v)[:2] for v in region.vertices]),
        "comfort_xy": tuple(to_world(landing, region.p_oo)[:2]),
        "table_wl_m": (cfg.physics.table.width_m, cfg.physics.table.length_m),
    }


def write_report(files: list[Path], out_dir: Path, cfg: Config) -> Path:
    messages, scale = [], 1.0
    for path in files:
        got, meta = read_complete(path, "the report", report.TOPICS)
        messages += got
        scale = float(meta.get("time_scale", scale))
    rep = report.build(messages, scale)
    pngs = report.figures_of(rep, table_geometry(cfg))
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        page = out_dir / f"{files[0].stem}-report.html"
        page.write_text(report.page(rep, pngs, f"Session {files[0].stem}", [p.name for p in files]), encoding="utf-8")
    except OSError as err:
        raise TtbotError(f"report: cannot write to {out_dir}: {err.strerror or err}") from None
    return page


def run(args: argparse.Namespace, cfg: Config) -> int:
    t0 = time.perf_counter()
    files = session_files(args.session) if args.session.is_file() else [args.session]  # the reader says what is wrong
    page = write_report(files, args.out, cfg)
    result = {"page": str(page), "recordings": [str(f) for f in files], "seconds": time.perf_counter() - t0}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"report {page} ({len(files)} recording{'s' * (len(files) > 1)}, {result['seconds']:.1f} s)")
    return 0
