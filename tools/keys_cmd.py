"""`ttbot keys init [--dir D] [--force]`: the CURVE key pairs of every service and the operator tools.

One pair per service (services/registry.py) and one for the operator tools (`operator`: ttbot
status, ttbot ctl, ttbot arm reset), written by pyzmq (`NAME.key`, `NAME.key_secret`) into a
folder made 0700, as the missing parents it makes (a service refuses a runtime folder
others may enter), with the secret files 0600 (services/auth.py). Existing pairs are kept unless
--force. For a second host, copy the whole folder there (keeping its modes: `scp -rp`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ttbot.services.auth import create_keys, make_private_folder
from ttbot.services.registry import key_names
from ttbot.services.transport import keys_dir
from ttbot.settings import Config


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("keys", help="make the CURVE keys of the services and operator tools")
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    q = actions.add_parser("init", parents=[common], help="a key pair per service and one for the operator tools")
    q.add_argument("--dir", default=None, help="the key folder (default: bus.keys_dir)")
    q.add_argument("--force", action="store_true", help="replace existing key pairs")
    return {"keys init": run_init}


def run_init(args: argparse.Namespace, cfg: Config) -> int:
    folder = Path(args.dir) if args.dir else keys_dir(cfg.bus)
    names = key_names()
    parents = [p for p in make_private_folder(folder) if p != folder]
    made = create_keys(folder, names, force=args.force)
    kept = len(names) - len(made)
    for parent in parents:
        print(f"ttbot keys: made {parent} (0700), a missing parent of the key folder")
    print(f"ttbot keys: {len(made)} key pair(s) made in {folder} ({', '.join(made) or 'none'})", end="")
    print(f"; {kept} kept (--force replaces them)" if kept else "")
    return 0
