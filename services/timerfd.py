"""A Linux timerfd for the service loop: the poller wakes once, at a timer's due time.

zmq polls in whole milliseconds, so a timer due in 3.7 ms is a poll of 3 ms and then a sleep of
0.7 ms: two wake-ups per tick, and a wake-up costs 40-80 us of CPU on the 2-core host
(docs/notes/realtime-runs.md; the sleep alone is 13 % of the servo process's samples). A timerfd armed at
the due time on CLOCK_MONOTONIC (`time.monotonic`'s clock) is readable then, to the microsecond,
and the poller watches it beside the sockets. Written here with ctypes because `os.timerfd_create`
comes only with Python 3.13; where libc has no timerfd (not Linux) `open_timer` returns None and
the loop polls in whole milliseconds and sleeps the rest.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os

CLOCK_MONOTONIC = 1
TFD_NONBLOCK, TFD_CLOEXEC = os.O_NONBLOCK, os.O_CLOEXEC  # as the kernel defines them
TFD_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


class TimerFd:
    """One-shot absolute timer on CLOCK_MONOTONIC; `fd` is readable from the armed time on."""

    def __init__(self, libc: ctypes.CDLL) -> None:
        self._settime = libc.timerfd_settime
        self._settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Itimerspec), ctypes.c_void_p]
        fd = libc.timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC)
        if fd < 0:
            raise OSError(ctypes.get_errno(), "timerfd_create failed")
        self.fd = fd
        self._spec = _Itimerspec()
        self._armed: float | None = None

    def arm(self, due: float) -> None:
        """Readable at monotonic time `due` [s] (rounded up to the nanosecond: never before it)."""
        if due == self._armed:
            return
        ns = max(1, math.ceil(due * 1e9))
        self._spec.it_value.tv_sec, self._spec.it_value.tv_nsec = divmod(ns, 1_000_000_000)
        if self._settime(self.fd, TFD_TIMER_ABSTIME, ctypes.byref(self._spec), None) != 0:
            raise OSError(ctypes.get_errno(), "timerfd_settime failed")
        self._armed = due

    def clear(self) -> None:
        """Take the expiry (the fd is no longer readable); the next `arm` sets it again."""
        with contextlib.suppress(BlockingIOError):
            os.read(self.fd, 8)
        self._armed = None

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)


def open_timer() -> TimerFd | None:
    """A timerfd, or None where the C library has none."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.timerfd_create  # noqa: B018 - AttributeError where there is none
        return TimerFd(libc)
    except (AttributeError, OSError):
        return None
