"""The arm's motion thread: strike intents planned beside the servo cycle, never inside its deadline.

The servo cycle hands each accepted intent over with the setpoints it starts from (`submit`) and
picks finished strokes up at its next cycle (`done`). The thread has its own arm model (its own
pinocchio data: the cycle's is never touched from here); a newer intent that arrives while one
waits replaces it (counted: superseded), the one being planned finishes. Python's GIL is shared
with the cycle: the arm service keeps the switch interval at 0.5 ms, so the planner lets a waiting
cycle in within about that (a C call of pinocchio's may hold it longer): `ttbot bench --case
arm.cycles_while_planning` measured cycles late after their slot p50 0.11 / p99 0.25 / max 2.0 ms
with a stroke planned every 60 ms beside them (0.11 / 0.25 / 0.36 ms alone).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from ttbot.arm.motion import StartState
from ttbot.arm.servo_correction import CorrectedStroke
from ttbot.bus.messages import ArmCommand
from ttbot.errors import PlanningRefusal

log = logging.getLogger("ttbot.arm")

Plan = Callable[[ArmCommand, StartState], CorrectedStroke]  # raises PlanningRefusal


@dataclass(frozen=True)
class Planned:
    """A finished plan: the stroke, or why there is none; and how long planning took [s]."""

    intent: ArmCommand
    start: StartState
    stroke: CorrectedStroke | None
    refused: str  # "" when planned, else "reason: detail"
    reason: str  # the refusal's reason alone (a counter's name)
    took_s: float
    tag: int  # the caller's tag of the submission (the arm's generation: plans from before a stop are dropped)


class MotionThread:
    """One planning thread with a one-intent queue."""

    def __init__(self, plan: Plan) -> None:
        self._plan = plan
        self._lock = threading.Condition()
        self._waiting: tuple[ArmCommand, StartState, int] | None = None
        self._done: list[Planned] = []
        self._busy = False
        self._stop = False
        self.superseded = 0
        self.failed = 0  # plans that raised something else than a refusal (a bug: logged)
        self._thread = threading.Thread(target=self._run, name="motion", daemon=True)
        self._thread.start()

    def submit(self, intent: ArmCommand, start: StartState, tag: int = 0) -> None:
        with self._lock:
            if self._waiting is not None:
                self.superseded += 1
            self._waiting = (intent, start, tag)
            self._lock.notify()

    def done(self) -> list[Planned]:
        """The plans finished since the last call, oldest first."""
        with self._lock:
            out, self._done = self._done, []
        return out

    def wait_idle(self, timeout_s: float = 5.0) -> bool:
        """Block until nothing waits or is being planned (tests, a clean stop); False on timeout."""
        end = time.monotonic() + timeout_s
        with self._lock:
            while self._waiting is not None or self._busy:
                left = end - time.monotonic()
                if left <= 0.0:
                    return False
                self._lock.wait(left)
        return True

    def close(self) -> None:
        with self._lock:
            self._stop = True
            self._lock.notify_all()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while True:
            with self._lock:
                while self._waiting is None and not self._stop:
                    self._lock.wait()
                if self._stop:
                    return
                (intent, start, tag), self._waiting = self._waiting, None
                self._busy = True
            t0 = time.perf_counter()
            stroke, refused, reason = None, "", ""
            try:
                stroke = self._plan(intent, start)
            except PlanningRefusal as err:
                refused, reason = f"{err.reason}: {err.detail}", err.reason
            except Exception as err:  # a bug in planning: refused, logged, the thread goes on
                self.failed += 1
                refused, reason = f"internal error: {type(err).__name__}: {err}", "internal_error"
                log.error(f"motion planning failed: {refused}")
            done = Planned(intent, start, stroke, refused, reason, time.perf_counter() - t0, tag)
            with self._lock:
                self._done.append(done)
                self._busy = False
                self._lock.notify_all()
