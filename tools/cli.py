"""The `ttbot` command: one entry point, a subcommand per job (tools/commands.py lists them).

Every subcommand takes --config FILE (repeatable, later wins) and --set dotted.key=value.
A bad config or input ends the command with one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ttbot.tools import service_cmd
from ttbot.tools.args import BUS_ONLY, config_args, run_command


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] and argv[0] in BUS_ONLY:  # answered in a fraction of a second: the whole schema is not loaded
        parser = argparse.ArgumentParser(prog="ttbot")
        handlers = service_cmd.register(parser.add_subparsers(dest="command", required=True), config_args())
    else:
        from ttbot.tools.commands import build_parser  # every command's modules: not for status and ctl

        parser, handlers = build_parser()
    return run_command(parser, handlers, argv)


if __name__ == "__main__":
    sys.exit(main())
