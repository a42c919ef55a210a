"""`ttbot export SESSION.mcap --out FILE.mcap`: a recording as channels Foxglove shows.

The recording's msgpack channels (kept as they are for `ttbot replay`) go through the scene
builder (app/viz/scene.py) into a new MCAP file written by the Foxglove SDK: 3D scene updates,
the fsm's log and state, latencies, landings and each process's counters, open in Foxglove
with config/foxglove/ttbot.json as the layout.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from ttbot.arm.kinematics import ArmModel
from ttbot.config import config_dir
from ttbot.record.session import PROFILE, RecordingError, read_complete
from ttbot.settings import Config
from ttbot.strategy.region import LandingRegion
from ttbot.viz.channels import ViewChannels
from ttbot.viz.scene import INPUTS, SceneBuilder, view_topics


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("export", parents=[common], help="a recording as a Foxglove-ready MCAP file (3D scene, plots)")
    p.add_argument("session", type=Path, help="a recording (ttbot sim / the recorder)")
    p.add_argument("--out", type=Path, required=True, help="the new MCAP file (never overwritten)")
    p.add_argument("--json", action="store_true", help="one JSON object on the last line")
    return {"export": run}


def scene_builder(cfg: Config) -> SceneBuilder:
    return SceneBuilder(
        cfg.viewer,
        ArmModel(cfg.arm, cfg.frames.shoulder, config_dir()),
        cfg.physics.table,
        LandingRegion.of(cfg.strategy.region),
        cfg.frames.landing,
        cfg.hitting.plane_y_m,
        cfg.sim.rally.racket_radius_m,
    )


def export(src: Path, out: Path, cfg: Config) -> dict:
    """The viewer's channels of the recording src into out (a new file); what was written."""
    if out.exists():
        raise RecordingError(f"{out}: exists already; give another --out (an export never overwrites)")
    if not out.parent.is_dir():
        raise RecordingError(f"{out}: no such folder {out.parent}")
    builder = scene_builder(cfg)
    messages, _ = read_complete(src, "the export", INPUTS, builder.wants)  # what the scene cannot show, undecoded
    context = foxglove.Context()
    channels = ViewChannels(context, view_topics(list(cfg.bus.endpoints)))
    options = MCAPWriteOptions(compression=MCAPCompression.Zstd, profile=PROFILE)
    try:
        writer = foxglove.open_mcap(out, context=context, writer_options=options)
    except Exception as err:  # the SDK raises its own (Rust) error types for a path it cannot create
        raise RecordingError(f"{out}: cannot write it: {err}") from None
    try:
        for rec in messages:
            for topic, payload in builder.feed(rec.msg, rec.log_time_s):
                channels.log(topic, payload, int(rec.log_time_s * 1e9))
    finally:
        writer.close()
        channels.close()
    return {"messages_in": len(messages), "messages_out": channels.logged, "bytes": out.stat().st_size}


def run(args: argparse.Namespace, cfg: Config) -> int:
    t0 = time.perf_counter()
    result = export(args.session, args.out, cfg) | {"out": str(args.out), "seconds": time.perf_counter() - t0}
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"exported {result['messages_in']} recorded messages as {result['messages_out']} viewer messages to "
            f"{args.out} ({result['bytes'] / 1e6:.1f} MB, {result['seconds']:.1f} s); open it in Foxglove with "
            f"the layout config/foxglove/ttbot.json"
        )
    return 0
