"""The fork server's process, started by tools/supervisor.py's ForkServer (its docstring says why):
every command's and service's modules imported once, then, per request on its socket, a fork
that runs `ttbot service NAME ...` with the request's stdio, nice level and priority.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import sys
import traceback

from ttbot.tools.supervisor import prctl, schedule

PR_SET_NAME = 15


def zygote(fd: int) -> None:
    """The fork server's process: import everything once, then fork a service per request."""
    sock = socket.socket(fileno=fd)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the supervisor's to handle; EOF ends us
    try:
        from ttbot.services.registry import SERVICES, factory  # in the try: a failed import is told to the supervisor
        from ttbot.tools.commands import build_parser

        build_parser()  # every command's module
        for name in SERVICES:
            factory(name)  # every service's module, and what they import
        threads = len(os.listdir("/proc/self/task")) if os.path.isdir("/proc/self/task") else 0
        sock.send(json.dumps({"ready": True, "threads": threads}).encode())
    except Exception as err:  # the supervisor falls back to exec and says why
        sock.send(json.dumps({"ready": False, "error": f"{type(err).__name__}: {err}"}).encode())
        return
    while True:
        try:
            data, fds, _, _ = socket.recv_fds(sock, 65536, 2)
        except OSError:
            return
        if not data:
            return
        try:
            request = json.loads(data)
            pid = _fork_service(sock, request, fds)
            sock.send(json.dumps({"pid": pid}).encode())
        except Exception as err:  # a bad request or a failed fork: said, and we serve on
            sock.send(json.dumps({"error": f"{type(err).__name__}: {err}"}).encode())
        finally:
            for f in fds:
                os.close(f)


def _fork_service(sock: socket.socket, request: dict, fds: list[int]) -> int:
    """Fork twice (the middle process exits at once, so the service is re-parented to the
    supervisor, our subreaper); the service's pid."""
    read, write = os.pipe()
    sys.stdout.flush()
    sys.stderr.flush()
    middle = os.fork()
    if middle == 0:
        try:
            os.close(read)
            service = os.fork()
            if service == 0:
                os.close(write)
                _run_forked(sock, request, fds)
            os.write(write, str(service).encode())
        finally:
            os._exit(0)
    os.close(write)
    pid = int(os.read(read, 32) or b"0")
    os.close(read)
    os.waitpid(middle, 0)
    if not pid:
        raise OSError("fork failed")
    return pid


def _run_forked(sock: socket.socket, request: dict, fds: list[int]) -> None:
    """In the forked service: its own stdio, default signals, its priority, then `ttbot service ...`."""
    code = 1
    try:
        sock.close()
        os.dup2(fds[0], 1)
        os.dup2(fds[1], 2)
        for f in fds:
            os.close(f)
        for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGCHLD, signal.SIGPIPE):
            signal.signal(sig, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        schedule(int(request["nice"]), int(request["priority"]))
        prctl(PR_SET_NAME, f"ttbot-{request['argv'][1]}"[:15].encode())  # what ps -o comm and top show
        from ttbot.tools.args import run_command  # both loaded by zygote() before the fork
        from ttbot.tools.commands import build_parser

        sys.argv = ["ttbot", *request["argv"]]
        code = run_command(*build_parser(), request["argv"])
    except SystemExit as done:
        code = done.code if isinstance(done.code, int) else 1
    except BaseException:
        traceback.print_exc()
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)
