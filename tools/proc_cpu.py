"""CPU time of processes from /proc (Linux): what each process of a session cost.

/proc/PID/stat fields 14 and 15 (utime, stime) count the CPU time of every thread of the
process in clock ticks. A process that is gone reads as None.
"""

from __future__ import annotations

import os
from pathlib import Path

TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _ticks(stat: str) -> int:
    fields = stat[stat.rindex(")") + 2 :].split()  # after the command name, which may hold spaces
    return int(fields[11]) + int(fields[12])  # utime, stime (fields 14, 15 of the whole line)


def cpu_s(pid: int) -> float | None:
    """CPU seconds the process has used so far (all threads), None when it is gone."""
    try:
        return _ticks(Path(f"/proc/{pid}/stat").read_text()) * TICK_S
    except (OSError, ValueError, IndexError):
        return None


class CpuMeter:
    """CPU shares of named processes over a span of wall time: start(), then shares()."""

    def __init__(self) -> None:
        self.start_cpu: dict[str, tuple[int, float]] = {}
        self.t0 = 0.0

    def start(self, pids: dict[str, int], now_s: float) -> None:
        self.t0 = now_s
        self.start_cpu = {name: (pid, cpu) for name, pid in pids.items() if (cpu := cpu_s(pid)) is not None}

    def shares(self, pids: dict[str, int], now_s: float) -> dict[str, float | None]:
        """Per process: its CPU over the span as a share of one core (None: it was restarted or gone)."""
        span = max(now_s - self.t0, 1e-9)
        out: dict[str, float | None] = {}
        for name, (pid, cpu0) in self.start_cpu.items():
            cpu = cpu_s(pid) if pids.get(name) == pid else None
            out[name] = None if cpu is None else (cpu - cpu0) / span
        return out
