"""Start the services as child processes and keep them running, as systemd would.

Each service is `python -m tools.cli service NAME` with the same config arguments. A child
that exits is restarted after a back-off (doubling from restart_s up to 10 s); SIGINT/SIGTERM
stop every child with SIGTERM, then SIGKILL after stop_timeout_s. Children get their nice level
and, where given and permitted (CAP_SYS_NICE, or root), SCHED_FIFO real-time scheduling as the
systemd drop-ins give them; a refusal is reported once and the child runs at normal priority.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

MAX_BACKOFF_S = 10.0


@dataclass
class Child:
    name: str
    argv: list[str]
    log: IO | None
    proc: subprocess.Popen | None = None
    restarts: int = 0
    due: float = 0.0  # when to start it again after it died [s]
    backoff_s: float = 1.0
    started: float = field(default=0.0)


def _schedule(nice: int, priority: int) -> None:
    """In the child before exec: its nice level and real-time priority (kept through exec)."""
    if nice:
        os.nice(nice)
    if priority:
        with contextlib.suppress(OSError):  # not permitted: the parent sees the normal policy and says so
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))


class Supervisor:
    def __init__(
        self,
        names: list[str],
        config_args: list[str],
        log_dir: Path | None,
        restart_s: float = 1.0,
        nice: dict[str, int] | None = None,
        realtime: dict[str, int] | None = None,
    ) -> None:
        self.restart_s = restart_s
        self.nice = nice or {}
        self.realtime = realtime or {}
        self.notes: list[str] = []  # what poll() has still to report
        self.children: dict[str, Child] = {}
        for name in names:
            argv = [sys.executable, "-m", "tools.cli", "service", name, *config_args]
            log = None
            if log_dir is not None:
                log_dir.mkdir(parents=True, exist_ok=True)
                log = open(log_dir / f"{name}.log", "ab")  # noqa: SIM115 - closed in stop()
            self.children[name] = Child(name, argv, log, backoff_s=restart_s)

    def start(self, names: list[str] | None = None) -> None:
        for name in names or list(self.children):
            self._spawn(self.children[name])

    def _spawn(self, child: Child) -> None:
        out = child.log if child.log is not None else None
        nice, priority = self.nice.get(child.name, 0), self.realtime.get(child.name, 0)
        child.proc = subprocess.Popen(
            child.argv,
            stdout=out,
            stderr=subprocess.STDOUT if out else None,
            preexec_fn=(lambda: _schedule(nice, priority)) if nice or priority else None,
        )
        child.started = time.monotonic()
        if priority and os.sched_getscheduler(child.proc.pid) != os.SCHED_FIFO and not child.restarts:
            self.notes.append(f"{child.name}: real-time scheduling not permitted here, normal priority")

    def poll(self) -> list[str]:
        """Restart children that died; returns what happened, one line each."""
        events, now = self.notes, time.monotonic()
        self.notes = []
        for child in self.children.values():
            if child.proc is None:
                if child.due and now >= child.due:
                    child.due = 0.0
                    self._spawn(child)
                    events.append(f"{child.name}: restarted (restart {child.restarts})")
                continue
            code = child.proc.poll()
            if code is None:
                if now - child.started > 30.0:
                    child.backoff_s = self.restart_s  # it ran a while: the next failure is a new one
                continue
            child.proc, child.restarts = None, child.restarts + 1
            child.due = now + child.backoff_s
            events.append(f"{child.name}: exited with status {code}, restart in {child.backoff_s:.1f} s")
            child.backoff_s = min(child.backoff_s * 2.0, MAX_BACKOFF_S)
        return events

    def stop(self, timeout_s: float = 5.0) -> dict[str, int | None]:
        """SIGTERM every child, SIGKILL what is left after timeout_s; their exit codes."""
        for child in self.children.values():
            if child.proc is not None and child.proc.poll() is None:
                child.proc.terminate()
        deadline = time.monotonic() + timeout_s
        codes: dict[str, int | None] = {}
        for child in self.children.values():
            if child.proc is not None:
                try:
                    codes[child.name] = child.proc.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    child.proc.kill()
                    codes[child.name] = child.proc.wait()
            if child.log is not None:
                child.log.close()
        return codes
