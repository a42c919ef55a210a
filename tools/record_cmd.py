"""`ttbot record recover FILE [--out FILE]`: a complete MCAP file from a cut-off recording."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ttbot.record.recover import recover
from ttbot.settings import Config


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("record", help="session recordings")
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    rec = actions.add_parser(
        "recover", parents=[common], help="write every complete chunk of a killed recording to a valid MCAP file"
    )
    rec.add_argument("file", type=Path, help="the recording (a killed recorder's, or one that ran out of disk)")
    rec.add_argument(
        "--out", type=Path, default=None, help="the new file (default FILE.recovered.mcap; never overwritten)"
    )
    rec.add_argument("--json", action="store_true", help="one JSON object on the last line")
    return {"record recover": run_recover}


def run_recover(args: argparse.Namespace, cfg: Config) -> int:
    out = args.out or args.file.with_name(f"{args.file.stem}.recovered{args.file.suffix}")
    r = recover(args.file, out, cfg.recorder.chunk_size_bytes)
    result = {
        "out": str(r.out),
        "messages": r.messages,
        "chunks": r.chunks,
        "complete_source": r.complete_source,
        "lost_bytes": r.source_bytes - r.kept_bytes,
        "stop": r.stop,
    }
    if args.json:
        print(json.dumps(result))
    elif r.complete_source:
        print(f"{args.file} was complete: {r.messages} messages copied to {r.out}")
    else:
        print(
            f"recovered {r.messages} messages in {r.chunks} complete chunks to {r.out}; {args.file} is readable "
            f"up to byte {r.kept_bytes} of {r.source_bytes} ({r.stop})"
        )
    return 0
