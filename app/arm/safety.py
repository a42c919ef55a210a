"""The servo loop's safety layer, independent of the planner.

A setpoint outside the joint range, or asking more than the joint velocity or acceleration
limits of the previous setpoints, is never sent: it is clamped to the nearest allowed value,
and each clamp is counted by kind so that it is reported. A non-finite setpoint is rejected
(the previous one is held).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

MAX_GAP_PERIODS = 4.0  # a longer gap between servo cycles counts as this many periods


def cycle_time(elapsed_s: float, period_s: float) -> float:
    """The time a servo cycle stands for [s]: the real time since the last one, within half a
    period and MAX_GAP_PERIODS periods (a long silence is not one big step). The limiter and the
    simulated drives both measure a cycle so."""
    return min(max(elapsed_s, 0.5 * period_s), MAX_GAP_PERIODS * period_s)


class SafetyLimiter:
    """Clamps a stream of joint setpoints [rad] sent every dt [s]."""

    def __init__(self, q_min, q_max, dq_max, ddq_max, dt_s: float) -> None:
        self.q_min, self.q_max = np.asarray(q_min, float), np.asarray(q_max, float)
        self.dq_max, self.ddq_max = np.asarray(dq_max, float), np.asarray(ddq_max, float)
        self.dt = dt_s
        self.counts: Counter[str] = Counter()
        self._q: np.ndarray | None = None  # last setpoint sent
        self._dq = np.zeros(len(self.q_min))  # its velocity

    def reset(self, q: np.ndarray) -> None:
        """Start from the measured position, at rest."""
        self._q = np.clip(np.asarray(q, float), self.q_min, self.q_max)
        self._dq = np.zeros(len(self.q_min))

    def limit(self, q_cmd: np.ndarray, dt_s: float | None = None) -> np.ndarray:
        """The setpoint to send for the wanted q_cmd, dt_s [s] after the last one (default: the period).

        A host cycle that comes late samples the trajectory further on: measured over the real
        time between setpoints that is the same velocity, not a jump to be clamped."""
        if self._q is None:
            raise RuntimeError("reset() the limiter with the measured position first")
        dt = self.dt if dt_s is None else float(dt_s)
        q = np.asarray(q_cmd, float)
        if q.shape != self._q.shape or not np.all(np.isfinite(q)):
            self.counts["rejected"] += 1
            q = self._q + self._dq * dt
        if np.any((q < self.q_min) | (q > self.q_max)):
            self.counts["position"] += 1
            q = np.clip(q, self.q_min, self.q_max)
        dq = (q - self._q) / dt
        # acceleration first: the velocity may only change by ddq_max dt per cycle
        dq_lo, dq_hi = self._dq - self.ddq_max * dt, self._dq + self.ddq_max * dt
        if np.any((dq < dq_lo) | (dq > dq_hi)):
            self.counts["acceleration"] += 1
            dq = np.clip(dq, dq_lo, dq_hi)
        if np.any(np.abs(dq) > self.dq_max):
            self.counts["velocity"] += 1
            dq = np.clip(dq, -self.dq_max, self.dq_max)
        q = np.clip(self._q + dq * dt, self.q_min, self.q_max)
        self._dq = (q - self._q) / dt
        self._q = q
        return q.copy()
