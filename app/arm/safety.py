"""The servo loop's safety layer, independent of the planner.

A setpoint outside the joint range, or asking more than the joint velocity or acceleration
limits of the previous setpoints, is never sent: it is clamped to the nearest allowed value,
and each clamp is counted by kind so that it is reported. A non-finite setpoint is rejected
(the previous one is held).
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np


def stopping_speed(distance: float, ddq_max: float, dt_s: float) -> float:
    """The highest speed [rad/s] from which a joint, moving `distance` [rad] at most, still stops:
    braking by u = ddq_max dt_s per step, a speed v covers D(v) = dt [(n+1) v - u n (n+1) / 2]
    with n = floor(v / u) steps after this one, then stands. D(n u) = dt u n (n+1) / 2, so the n
    of `distance` is the floor of the root of that, and D(v) = distance is linear on its interval."""
    d = distance if distance > 0.0 else 0.0
    u = ddq_max * dt_s
    n = math.floor(0.5 * (math.sqrt(1.0 + 8.0 * d / (dt_s * u)) - 1.0))
    return d / ((n + 1.0) * dt_s) + 0.5 * u * n


class SafetyLimiter:
    """Clamps a stream of joint setpoints [rad] sent every dt [s].

    The setpoint moves towards the command, never faster than the joint can still stop at it
    (the relative speed to a moving command likewise) or before a joint limit, within the
    velocity and acceleration limits. So a jump of the command is followed without overshoot,
    and a rejected (non-finite) command brings the joint to a stop at ddq_max and holds it."""

    def __init__(self, q_min, q_max, dq_max, ddq_max, dt_s: float) -> None:
        self.q_min, self.q_max = np.asarray(q_min, float), np.asarray(q_max, float)
        self.dq_max, self.ddq_max = np.asarray(dq_max, float), np.asarray(ddq_max, float)
        self.dt = dt_s
        self.counts: Counter[str] = Counter()
        self.n = len(self.q_min)
        self._lo, self._hi = [float(v) for v in self.q_min], [float(v) for v in self.q_max]
        self._v, self._a = [float(v) for v in self.dq_max], [float(v) for v in self.ddq_max]
        self._q: list[float] | None = None  # last setpoint sent [rad]
        self._dq = [0.0] * self.n  # its velocity [rad/s]
        self._cmd: list[float] = []  # last valid command (its motion is the command's velocity)

    def reset(self, q: np.ndarray) -> None:
        """Start from the measured position, at rest."""
        self._q = [float(v) for v in np.clip(np.asarray(q, float), self.q_min, self.q_max)]
        self._dq = [0.0] * self.n
        self._cmd = list(self._q)

    def limit(self, q_cmd: np.ndarray, dt_s: float | None = None) -> np.ndarray:
        """The setpoint to send for the wanted q_cmd, dt_s [s] after the last one (default: the period).

        A missed cycle samples the trajectory whole periods further on (app/arm/cycle.py): over
        the periods between setpoints that is the same velocity, not a jump to be clamped.

        Written joint by joint in plain floats: for seven joints that is half the instructions of
        the numpy version (its calls cost more than the arithmetic), at 250 Hz in the servo loop."""
        if self._q is None:
            raise RuntimeError("reset() the limiter with the measured position first")
        dt = self.dt if dt_s is None else float(dt_s)
        q_in = np.asarray(q_cmd, float)
        reject = q_in.shape != (self.n,) or not np.isfinite(q_in).all()
        if reject:
            self.counts["rejected"] += 1
        hit: set[str] = set()
        q_new = [0.0] * self.n
        for j in range(self.n):
            q_prev, v_prev, a, v_lim = self._q[j], self._dq[j], self._a[j], self._v[j]
            lo_q, hi_q = self._lo[j], self._hi[j]
            if reject:  # hold: brake to a stop at the acceleration limit
                v = max(abs(v_prev) - a * dt, 0.0) * (1.0 if v_prev > 0.0 else -1.0)
            else:
                q = _clamp(float(q_in[j]), lo_q, hi_q, hit, "position")
                v_cmd = _clamp((q - self._cmd[j]) / dt, -v_lim, v_lim)  # the command's own velocity
                self._cmd[j] = q
                e = q - q_prev
                # closing on the command no faster than the joint can still stop at it: no overshoot
                closing = stopping_speed(abs(e), a, dt)
                v = v_cmd + _clamp(e / dt - v_cmd, -closing, closing, hit, "braking")
                # acceleration first: the velocity may only change by ddq_max dt per cycle
                v = _clamp(v, v_prev - a * dt, v_prev + a * dt, hit, "acceleration")
                v = _clamp(v, -v_lim, v_lim, hit, "velocity")
            # never faster towards a joint limit than what stops before it
            v = min(max(v, -stopping_speed(q_prev - lo_q, a, dt)), stopping_speed(hi_q - q_prev, a, dt))
            q_new[j] = min(max(q_prev + v * dt, lo_q), hi_q)
            self._dq[j] = (q_new[j] - q_prev) / dt
            self._q[j] = q_new[j]
        for kind in hit:
            self.counts[kind] += 1
        return np.array(q_new)


def _clamp(x: float, lo: float, hi: float, hit: set[str] | None = None, kind: str = "") -> float:
    """x within [lo, hi]; a clamp of more than round-off is noted under `kind` in `hit`."""
    y = lo if x < lo else hi if x > hi else x
    if hit is not None and abs(y - x) > 1e-12:
        hit.add(kind)
    return y
