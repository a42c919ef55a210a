"""`ttbot config show|check`: the effective configuration, validated."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ttbot.config import config_dir, load_layers, merge_layers
from ttbot.config.report import effective_keys, toml_key, toml_value
from ttbot.schema import to_plain
from ttbot.settings import Config


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("config", help="show or check the configuration")
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    show = actions.add_parser("show", parents=[common], help="print every effective key with its comment and source")
    show.add_argument("--json", action="store_true", help="print JSON instead of TOML")
    actions.add_parser("check", parents=[common], help="validate; one line per problem, exit 2")
    return {"config show": show_config, "config check": check_config}


def show_config(args: argparse.Namespace, cfg: Config) -> int:
    """Every effective key as TOML, each with its comment and the layer its value came from."""
    if args.json:
        print(json.dumps(to_plain(cfg), indent=2))
        return 0
    origin = merge_layers(load_layers(args.config, args.set))[1]
    table = None
    for key in effective_keys(cfg, origin):
        if key.table != table:
            print(f"\n[{key.table}]" if table is not None else f"[{key.table}]")
            table = key.table
        line = f"{toml_key(key.name)} = {toml_value(key.value)}"
        note = f"{key.comment} " if key.comment else ""
        print(f"{line:<40} # {note}({_layer_name(key.source)})")
    return 0


def _layer_name(source: str) -> str:
    """A layer's file as a reader finds it: inside the config folder relative to it."""
    path = Path(source)
    if path.is_absolute() and path.is_relative_to(config_dir()):
        return f"config/{path.relative_to(config_dir())}"
    return source


def check_config(args: argparse.Namespace, cfg: Config) -> int:
    layers = ["config/default.toml", *args.config] + [f"--set {s}" for s in args.set]
    print(f"config OK: {', '.join(layers)} (mode {cfg.mode.name})")
    return 0
