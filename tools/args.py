"""What the `ttbot` commands share, below the command itself (tools/cli.py): the config options
every subcommand takes and the files they name, the parser over a set of command modules, and
the run of one parsed command line on its config.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable, Sequence
from types import ModuleType
from typing import TYPE_CHECKING

from ttbot.bus.config import BusOnly, load_bus
from ttbot.config import config_dir
from ttbot.errors import TtbotError

if TYPE_CHECKING:
    from ttbot.settings import Config

Handler = Callable[[argparse.Namespace, "Config"], int]
BUS_ONLY = ("status", "ctl")  # operator commands that read only the [bus] table: no domain module is imported


def config_args() -> argparse.ArgumentParser:
    """The options every subcommand shares."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--config",
        action="append",
        default=[],
        metavar="FILE",
        help="overlay TOML file over config/default.toml (repeatable, later wins)",
    )
    common.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set one dotted key, e.g. --set physics.ball.k_d=0.12 (repeatable)",
    )
    return common


def overlays(args: argparse.Namespace) -> list[str]:
    """Config files of the command line: the --mode overlay (if any) first, then --config."""
    mode = getattr(args, "mode", None)
    files = [str(config_dir() / "modes" / f"{mode}.toml")] if mode else []
    return files + list(args.config)


def command_parser(modules: Iterable[ModuleType]) -> tuple[argparse.ArgumentParser, dict[str, Handler]]:
    """The `ttbot` parser over these command modules (each has register(sub, common)), and their handlers."""
    parser = argparse.ArgumentParser(prog="ttbot", description="Competitive table-tennis robot.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    common = config_args()
    handlers: dict[str, Handler] = {}
    for module in modules:
        handlers.update(module.register(sub, common))
    return parser, handlers


def run_command(parser: argparse.ArgumentParser, handlers: dict[str, Handler], argv: Sequence[str]) -> int:
    """Parse argv, load its config (only the [bus] table for BUS_ONLY) and run its handler: its exit
    status, 2 after a bad config or input (one line on stderr), 130 after Ctrl-C."""
    args = parser.parse_args(argv)
    key = args.command + (f" {args.action}" if getattr(args, "action", None) else "")
    try:
        if key in BUS_ONLY:
            cfg: Config | BusOnly = BusOnly(load_bus(overlays(args), args.set))
        else:
            from ttbot.settings import load_config  # every domain's config (the arm model too): not for BUS_ONLY

            cfg = load_config(overlays(args), args.set)
        return handlers[key](args, cfg)
    except TtbotError as err:
        print(f"ttbot: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
