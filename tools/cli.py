"""The `ttbot` command: one entry point, a subcommand per job.

Every subcommand takes --config FILE (repeatable, later wins) and --set dotted.key=value.
A bad config or input ends the command with one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from ttbot.config import config_dir, load_bus, load_config
from ttbot.config.bus import BusOnly
from ttbot.errors import TtbotError

if TYPE_CHECKING:
    from ttbot.config import Config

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


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, Handler]]:
    from ttbot.tools import (
        arm_cmd,
        bench,
        calibrate_cmd,
        config_cmd,
        drives_cmd,
        experiment_cmd,
        export_cmd,
        keys_cmd,
        predict_cmd,
        record_cmd,
        replay_cmd,
        report_cmd,
        service_cmd,
        sim_cmd,
        strategy_cmd,
        view_cmd,
    )

    parser = argparse.ArgumentParser(prog="ttbot", description="Competitive table-tennis robot.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    common = config_args()
    handlers: dict[str, Handler] = {}
    for module in (
        config_cmd,
        bench,
        sim_cmd,
        service_cmd,
        replay_cmd,
        record_cmd,
        export_cmd,
        report_cmd,
        strategy_cmd,
        experiment_cmd,
        predict_cmd,
        arm_cmd,
        drives_cmd,
        calibrate_cmd,
        keys_cmd,
        view_cmd,
    ):
        handlers.update(module.register(sub, common))
    return parser, handlers


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] and argv[0] in BUS_ONLY:  # answered in a fraction of a second: the whole schema is not loaded
        from ttbot.tools import service_cmd

        parser = argparse.ArgumentParser(prog="ttbot")
        handlers = service_cmd.register(parser.add_subparsers(dest="command", required=True), config_args())
    else:
        parser, handlers = build_parser()
    args = parser.parse_args(argv)
    key = args.command + (f" {args.action}" if getattr(args, "action", None) else "")
    try:
        cfg = BusOnly(load_bus(overlays(args), args.set)) if key in BUS_ONLY else load_config(overlays(args), args.set)
        return handlers[key](args, cfg)
    except TtbotError as err:
        print(f"ttbot: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
