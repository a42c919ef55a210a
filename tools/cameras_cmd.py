"""`ttbot cameras list|check`: the machine-vision cameras the SDK finds, and the configured ones
grabbing.

- `list`: every camera pylon finds: vendor, model, serial, interface, pixel format, AOI, the
  highest rate it reports; a camera another process holds is listed with that note.
- `check`: opens every configured pylon camera (capture.cameras with source "pylon") as the
  capture does (app/perception/rig.py), runs N trigger periods at their rate, and prints per
  camera the frames and their rate, the failed buffers and missed triggers, then the sets
  complete and the spread of a set's receipt times; exit 1 when a configured camera is missing
  (the others are still checked), 2 on a bad config.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ttbot.errors import DeviceError
from ttbot.perception.camera_clock import ReceiptClock
from ttbot.perception.frame_sets import FrameSet
from ttbot.perception.pylon import devices, summarise
from ttbot.perception.rig import CameraRig
from ttbot.settings import Config

SET_TIMEOUT_PERIODS = 4  # steps after the last trigger, for its frames to come


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("cameras", help="list the machine-vision cameras, or check the configured ones")
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    listing = actions.add_parser("list", parents=[common], help="every camera the SDK finds")
    listing.add_argument("--emulated", type=int, default=0, metavar="N", help="add N emulated cameras (pylon)")
    check = actions.add_parser("check", parents=[common], help="grab N frames of every configured camera")
    check.add_argument("--frames", type=int, default=200, metavar="N", help="frames per camera (default 200)")
    check.add_argument("--emulated", type=int, default=0, metavar="N", help="add N emulated cameras (pylon)")
    return {"cameras list": run_list, "cameras check": run_check}


def run_list(args: argparse.Namespace, cfg: Config) -> int:
    found = devices(args.emulated)
    if not found:
        print("no camera found")
        return 0
    print(f"{'vendor':<10} {'model':<22} {'serial':<14} {'interface':<14} {'format':<10} {'AOI':<18} max Hz")
    for info in found:
        d = summarise(info)
        rate = "-" if d.max_rate_hz is None else f"{d.max_rate_hz:.1f}"
        note = f"  ({d.note})" if d.note else ""
        print(
            f"{d.vendor:<10} {d.model:<22} {d.serial:<14} {d.interface:<14} {d.pixel_format:<10} {d.aoi:<18} {rate}"
            f"{note}"
        )
    return 0


def run_check(args: argparse.Namespace, cfg: Config) -> int:
    if args.frames < 1:
        raise DeviceError(f"--frames must be at least 1, not {args.frames}")
    names = [n for n in cfg.capture.cameras if cfg.cameras[n].source == "pylon"]
    if not names:
        raise DeviceError("no configured camera has source 'pylon' (capture.cameras)")
    devices(args.emulated)
    rig = CameraRig({n: cfg.cameras[n] for n in names}, cfg.capture.rig)
    for problem in rig.start(time.monotonic()):
        print(f"MISSING: {problem}")
    missing = sorted(rig.absent())
    spreads: list[float] = []
    complete = incomplete = 0
    start = due = time.monotonic()
    try:
        for _ in range((args.frames + SET_TIMEOUT_PERIODS) * cfg.capture.rig.polls_per_trigger):
            done, expired = rig.step(time.monotonic())
            complete += len(done)
            incomplete += len(expired)
            spreads += [spread_ms(s) for s in done]
            due = max(due + rig.step_period_s, time.monotonic())  # a slot a slow step ran over is skipped
            time.sleep(max(0.0, due - time.monotonic()))
        counts = rig.counters()
        delays = {n: m.receipt for n, m in rig.members.items()}
    finally:
        rig.close()
    wall = time.monotonic() - start
    for name in names:
        failed = counts.get(f"failed_{name}", 0)
        good = counts.get(f"frames_{name}", 0) - failed
        print(
            f"{name} ({cfg.cameras[name].device.serial}): {good} frames at {good / wall:.1f} Hz, "
            f"{failed} failed, {counts.get(f'missed_triggers_{name}', 0)} triggers missed"
            + (" (missing)" if name in missing else _delay(delays[name]))
        )
    sets = complete + incomplete
    text = f"spread of a set's receipt times p50 {np.median(spreads):.2f} ms, p99 {np.percentile(spreads, 99):.2f} ms"
    print(
        f"sets: {complete} of {sets} complete ({100 * complete / max(sets, 1):.1f} %); "
        + (text if spreads else "no set complete")
    )
    return 1 if missing else 0


def _delay(clock: ReceiptClock) -> str:
    """The trigger-to-receipt delay and its spread (the host's view of the exposure time)."""
    if not clock.ready:
        return ""
    return f"; trigger to receipt {1e3 * clock.delay_s:.1f} ms, spread {1e3 * clock.spread_s:.2f} ms"


def spread_ms(s: FrameSet) -> float:
    """The spread of a set's receipt times [ms]: how far apart the cameras handed its frames over."""
    t = [f.t_received_s for f in s.frames.values()]
    return 1e3 * (max(t) - min(t))
