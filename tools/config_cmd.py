"""`ttbot config show|check`: the effective configuration, validated."""

from __future__ import annotations

import argparse
import json

import tomli_w

from ttbot.config import Config
from ttbot.schema import to_plain


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("config", help="show or check the configuration")
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    show = actions.add_parser("show", parents=[common], help="print the effective config as TOML")
    show.add_argument("--json", action="store_true", help="print JSON instead of TOML")
    actions.add_parser("check", parents=[common], help="validate; one line per problem, exit 2")
    return {"config show": show_config, "config check": check_config}


def show_config(args: argparse.Namespace, cfg: Config) -> int:
    plain = to_plain(cfg)
    print(json.dumps(plain, indent=2) if args.json else tomli_w.dumps(plain), end="\n" if args.json else "")
    return 0


def check_config(args: argparse.Namespace, cfg: Config) -> int:
    layers = ["config/default.toml", *args.config] + [f"--set {s}" for s in args.set]
    print(f"config OK: {', '.join(layers)} (mode {cfg.mode.name})")
    return 0
