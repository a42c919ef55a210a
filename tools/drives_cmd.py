"""`ttbot arm probe`: who answers on the arm's CAN bus; `ttbot arm reset`: clear a stopped arm
(an operator's request over the arm's control socket: CURVE, operator keys only)."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict

import canopen

from ttbot.arm.kinematics import ArmModel
from ttbot.arm.probe import NodeReport, probe
from ttbot.arm.servo_link import sim_drive_config
from ttbot.arm.sim_drives import DriveBank
from ttbot.config import config_dir
from ttbot.errors import DeviceError
from ttbot.services.arm import can_config
from ttbot.services.control import request
from ttbot.settings import Config


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("arm", help="the arm's drives: probe the bus")
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    probe_p = actions.add_parser(
        "probe", parents=[common], help="list every node on the CAN bus (exit 1: a joint missing)"
    )
    probe_p.add_argument(
        "--sim", action="store_true", help="probe simulated drives started on a private virtual bus (a demonstration)"
    )
    probe_p.add_argument("--listen", type=float, default=0.5, help="how long to wait for answers [s] (default 0.5)")
    probe_p.add_argument("--json", action="store_true", help="one JSON object on the last line")
    reset_p = actions.add_parser(
        "reset", parents=[common], help="clear a stopped arm: re-enable the drives where they stand (logged)"
    )
    reset_p.add_argument("--timeout", type=float, default=2.0, help="wait this long for the arm's answer [s]")
    return {"arm probe": run_probe, "arm reset": run_reset}


def run_reset(args: argparse.Namespace, cfg: Config) -> int:
    """The operator's reset, over the arm's authenticated control socket; exit 1 if refused."""
    reply = request(cfg, "arm", "reset", {}, args.timeout)
    print(f"arm: {reply.get('detail') or reply.get('error') or reply}")
    return 0 if reply.get("ok") else 1


def _hex(v: int | None, width: int = 8) -> str:
    return "-" if v is None else f"0x{v:0{width}X}"


def table(reports: list[NodeReport]) -> list[str]:
    head = f"{'node':>4}  {'device type':11}  {'vendor':10}  {'product':10}  {'rev':10}  {'serial':10}  "
    head += f"{'NMT':15}  {'CiA 402 state':20}  {'modes':14}  errors"
    lines = [head]
    for r in reports:
        errors = ", ".join(f"0x{e:08X}" for e in r.errors) or "none"
        modes = ",".join(r.modes) or "-"
        if r.mode_display is not None:
            modes += f" ({r.mode_display})"
        lines.append(
            f"{r.node_id:>4}  {_hex(r.device_type):11}  {_hex(r.vendor_id):10}  {_hex(r.product_code):10}  "
            f"{_hex(r.revision):10}  {_hex(r.serial):10}  {r.nmt:15}  {r.state or '-':20}  {modes:14}  {errors}"
        )
    return lines


def run_probe(args: argparse.Namespace, cfg: Config) -> int:
    can = can_config(cfg)
    if args.sim:
        can = type(can)(**{**asdict(can), "interface": "virtual", "channel": "ttbot-probe", "simulated": True})
    network = canopen.Network()
    bank_network = None
    try:
        try:
            network.connect(interface=can.interface, channel=can.channel, bitrate=can.bitrate)
        except Exception as err:  # python-can raises its own, OSError or ValueError by interface
            raise DeviceError(f"CAN bus {can.interface}:{can.channel}: {err}") from None
        if args.sim:
            bank_network = canopen.Network()
            bank_network.connect(interface=can.interface, channel=can.channel)
            arm = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())
            counts = [int(c) for c in can.units.to_counts(arm.q_wait)]
            period = 1.0 / can.servo_rate_hz
            DriveBank(
                bank_network,
                list(can.node_ids),
                config_dir() / can.eds,
                period,
                sim_drive_config(can, cfg.clock),
                counts,
            )
        reports = probe(network, args.listen)
    finally:
        for net in (network, bank_network):
            if net is not None and net.bus is not None:
                net.disconnect()
    found = {r.node_id for r in reports}
    missing = [n for n in can.node_ids if n not in found]
    not_drives = [r.node_id for r in reports if r.node_id in can.node_ids and not r.is_drive]
    if args.json:
        print(json.dumps({"nodes": [asdict(r) for r in reports], "missing": missing, "not_cia402": not_drives}))
    else:
        print(f"{can.interface}:{can.channel}: {len(reports)} node(s) answered")
        for line in table(reports):
            print(line)
        for n in missing:
            print(f"missing: node {n} (joint {list(can.node_ids).index(n) + 1}) did not answer")
        for n in not_drives:
            print(f"node {n} is not a CiA 402 drive")
    return 1 if missing or not_drives else 0
