"""CURVE keys and the ZAP handler: who may connect to which socket (pyzmq's zmq.auth).

A key folder holds one key pair per service and one per operator tool, as pyzmq writes them
(`NAME.key` the public key, `NAME.key_secret` the pair): `ttbot keys init` makes it (0700, the
secret files 0600), and a folder or secret file that others could read, or that another user
owns, is refused. Every process loads the public keys of the folder and its own pair.

A CURVE server socket names its ZAP domain, and the handler accepts a client only if its
public key is one the domain allows:

- "bus": the PUB sockets; any key of the folder (a service or an operator tool).
- "plan": the strategy engine's ROUTER; the state machine's key only (the one plan client).
- "control": each service's control socket; operator keys only (`operator`, `operator-*`).

A server socket also sets ZAP_ENFORCE_DOMAIN, so with no handler bound (a bug, a handler
closed early) libzmq refuses every client instead of letting all in.

The handler is pyzmq's `Authenticator` served by the process's own poller loop (`LoopZap`):
the services run one loop and no threads of their own, the handshakes happen at connect time
only, and a handshake waits at most one loop iteration. Tools without a loop (replay, the
bench's echo process) use pyzmq's `ThreadAuthenticator` with the same policy.
"""

from __future__ import annotations

import inspect
import logging
import os
import stat
from collections import Counter
from collections.abc import Iterable
from itertools import takewhile
from pathlib import Path
from typing import TYPE_CHECKING

import zmq
import zmq.auth

from ttbot.errors import TtbotError

if TYPE_CHECKING:
    from zmq.auth.thread import ThreadAuthenticator

log = logging.getLogger("ttbot.auth")

OPERATOR = "operator"  # the operator tools' key pair (ttbot status, ttbot ctl, ttbot arm reset)
PLAN_CLIENTS = ("fsm",)  # the services that ask the strategy engine for plans
MAX_ZAP_PER_READY = 64  # handshakes answered per loop iteration


def is_operator(name: str) -> bool:
    return name == OPERATOR or name.startswith(OPERATOR + "-")


def check_private(path: Path, what: str, folder: bool) -> None:
    """Refuse a folder (or secret file) that another user owns or that others may read or write."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise TtbotError(f"{what} {path} does not exist") from None
    if folder and not stat.S_ISDIR(st.st_mode):
        raise TtbotError(f"{what} {path} is not a folder")
    if not folder and not stat.S_ISREG(st.st_mode):
        raise TtbotError(f"{what} {path} is not a regular file")
    if st.st_uid != os.geteuid():
        raise TtbotError(f"{what} {path} belongs to uid {st.st_uid}, not to this user (uid {os.geteuid()}): refused")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        wanted = "0700" if folder else "0600"
        raise TtbotError(f"{what} {path} has mode {mode:04o}, others may use it: refused (chmod {wanted} {path})")


def make_private_folder(folder: Path) -> list[Path]:
    """Make folder and its missing parents, each 0700 (a parent others may enter is refused as a
    runtime folder); the folders made, outermost first. One TtbotError line, with the OS's reason,
    if one cannot be made."""
    missing = list(takewhile(lambda p: not p.exists(), (folder, *folder.parents)))[::-1]
    try:
        for path in missing:
            path.mkdir(mode=0o700, exist_ok=True)
    except OSError as err:
        raise TtbotError(f"key folder {folder} cannot be made: {err.filename}: {err.strerror}") from None
    return missing


def create_keys(folder: Path, names: Iterable[str], force: bool = False) -> list[str]:
    """A key pair per name in folder (made 0700, as its missing parents); the names made. Existing
    pairs are kept unless force."""
    make_private_folder(folder)
    check_private(folder, "key folder", folder=True)
    made = []
    old = os.umask(0o077)  # the secret file is never readable by others, not even for an instant
    try:
        for name in names:
            if (folder / f"{name}.key_secret").exists() and not force:
                continue
            public, secret = zmq.auth.create_certificates(folder, name)
            os.chmod(secret, 0o600)
            os.chmod(public, 0o644)  # not a secret; the folder keeps it to this user anyway
            made.append(name)
    finally:
        os.umask(old)
    return made


class KeyRing:
    """The public keys of a key folder, and the key pairs asked for (checked before they are read)."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        check_private(folder, "key folder", folder=True)
        self.public: dict[str, bytes] = {}  # name -> z85 public key
        for path in sorted(folder.glob("*.key")):
            try:
                key, _ = zmq.auth.load_certificate(path)
            except (OSError, ValueError) as err:
                raise TtbotError(f"key folder {folder}: {path.name}: {err}") from None
            self.public[path.stem] = key
        if not self.public:
            raise TtbotError(f"key folder {folder} holds no keys: make them with `ttbot keys init --dir {folder}`")
        self.names = {key: name for name, key in self.public.items()}

    def server_key(self, name: str) -> bytes:
        if name not in self.public:
            raise TtbotError(f"key folder {self.folder}: no public key of {name!r} ({name}.key)")
        return self.public[name]

    def pair(self, name: str) -> tuple[bytes, bytes]:
        """(public, secret) z85 keys of name; the secret file must be this user's, mode 0600."""
        path = self.folder / f"{name}.key_secret"
        check_private(path, "secret key file", folder=False)
        try:
            public, secret = zmq.auth.load_certificate(path)
        except (OSError, ValueError) as err:
            raise TtbotError(f"secret key file {path}: {err}") from None
        if secret is None:
            raise TtbotError(f"secret key file {path} holds no secret key")
        return public, secret

    def allowed(self, domain: str) -> dict[bytes, str]:
        """The public keys a server of this ZAP domain accepts, with their names."""
        if domain == "bus":
            return dict(self.names)
        if domain == "plan":
            return {k: n for k, n in self.names.items() if n in PLAN_CLIENTS}
        if domain == "control":
            return {k: n for k, n in self.names.items() if is_operator(n)}
        raise TtbotError(f"no ZAP domain {domain!r}")


DOMAINS = ("bus", "plan", "control")


class _Policy:
    """pyzmq's credentials provider for one domain: the keys it accepts; refusals counted and logged once per key."""

    def __init__(self, domain: str, allowed: dict[bytes, str], denied: Counter[str]) -> None:
        self.domain, self.allowed, self.denied = domain, allowed, denied
        self.logged: set[bytes] = set()

    def callback(self, domain: str, key: bytes) -> bool:
        if key in self.allowed:
            return True
        self.denied[domain] += 1
        if key not in self.logged and len(self.logged) < 100:
            self.logged.add(key)
            log.warning(
                f"refused a {domain} connection: unknown or unauthorised key",
                extra={"fields": {"domain": domain, "key": key.decode("ascii", "replace")}},
            )
        return False


def configure(auth: zmq.auth.Authenticator, ring: KeyRing) -> Counter[str]:
    """Install the three domains' policies on an authenticator; returns its refusal counter."""
    denied: Counter[str] = Counter()
    for domain in DOMAINS:
        auth.configure_curve_callback(domain, _Policy(domain, ring.allowed(domain), denied))
    return denied


class LoopZap(zmq.auth.Authenticator):
    """The ZAP handler on the caller's poller: register `zap_socket` and call `handle` when readable."""

    def __init__(self, ctx: zmq.Context, ring: KeyRing) -> None:
        super().__init__(ctx, log=logging.getLogger("zmq.auth"))
        self.denied = configure(self, ring)
        self.start()

    def handle(self) -> None:
        for _ in range(MAX_ZAP_PER_READY):
            try:
                msg = self.zap_socket.recv_multipart(flags=zmq.NOBLOCK)
            except zmq.Again:
                return
            result = self.handle_zap_message(msg)
            if inspect.iscoroutine(result):  # a coroutine since pyzmq 25; our policy never waits
                try:
                    result.send(None)
                except StopIteration:
                    continue
                result.close()
                raise RuntimeError("ZAP policy suspended")


def thread_zap(ctx: zmq.Context, ring: KeyRing) -> ThreadAuthenticator:
    """The same policy in pyzmq's own thread, for tools with no poller loop; stop() it when done."""
    from zmq.auth.thread import ThreadAuthenticator  # asyncio with it: not for the operator tools, which only connect

    auth = ThreadAuthenticator(ctx, log=logging.getLogger("zmq.auth"))
    auth.denied = configure(auth, ring)
    auth.start()
    return auth
