"""Ball flight with drag, Magnus effect and spin decay, integrated by fixed-step RK4.

Model (paper-notes "Physical facts"; Nakashima et al. 2010, eq. 1):
    dp/dt = v
    dv/dt = g - k_d |v| v + k_m (w x v)
    dw/dt = -k_w w                      (spin decay, exponential)

`rk4_step` is written on the nine state components with plain arithmetic only, so the same
function steps one ball held in Python floats (fast for one ball: no numpy call overhead)
and a batch held in numpy arrays of shape (N,). The spin equation is linear, so its RK4
stages are scalar factors of w.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from app.physics.model import BallParams, BallState

Components = tuple[Any, Any, Any, Any, Any, Any, Any, Any, Any]  # x, y, z, vx, vy, vz, wx, wy, wz

IX, IY, IZ = 0, 1, 2  # indices of the position components in a Components tuple


class Coefficients(NamedTuple):
    """The flight model's constants in the form rk4_step uses."""

    k_d: float  # drag [1/m]
    k_m: float  # Magnus [1/rad]
    k_w: float  # spin decay [1/s]
    g: float  # gravity magnitude [m/s^2]

    @staticmethod
    def of(ball: BallParams) -> Coefficients:
        return Coefficients(ball.k_d, ball.k_m, ball.spin_decay_per_s, ball.gravity_mps2)


def _acc(vx, vy, vz, mx, my, mz, c: Coefficients):
    # a = g - k_d |v| v + k_m (w x v), with m = k_m w passed in (saves work on arrays)
    kv = -c.k_d * (vx * vx + vy * vy + vz * vz) ** 0.5
    return (kv * vx + (my * vz - mz * vy), kv * vy + (mz * vx - mx * vz), kv * vz + (mx * vy - my * vx) - c.g)


def rk4_step(s: Components, h, c: Coefficients) -> Components:
    """One classical RK4 step of length h [s] (a float, or an array matching the components)."""
    x, y, z, vx, vy, vz, wx, wy, wz = s
    a = c.k_w * h
    f2 = 1.0 - 0.5 * a
    f3 = 1.0 - 0.5 * a * f2
    f4 = 1.0 - a * f3
    hh = 0.5 * h
    m1, m2, m3, m4 = c.k_m, c.k_m * f2, c.k_m * f3, c.k_m * f4
    a1x, a1y, a1z = _acc(vx, vy, vz, wx * m1, wy * m1, wz * m1, c)
    v2x, v2y, v2z = vx + hh * a1x, vy + hh * a1y, vz + hh * a1z
    a2x, a2y, a2z = _acc(v2x, v2y, v2z, wx * m2, wy * m2, wz * m2, c)
    v3x, v3y, v3z = vx + hh * a2x, vy + hh * a2y, vz + hh * a2z
    a3x, a3y, a3z = _acc(v3x, v3y, v3z, wx * m3, wy * m3, wz * m3, c)
    v4x, v4y, v4z = vx + h * a3x, vy + h * a3y, vz + h * a3z
    a4x, a4y, a4z = _acc(v4x, v4y, v4z, wx * m4, wy * m4, wz * m4, c)
    h6 = h / 6.0
    fw = 1.0 - a * (1.0 + 2.0 * f2 + 2.0 * f3 + f4) / 6.0
    return (
        x + h6 * (vx + 2.0 * (v2x + v3x) + v4x),
        y + h6 * (vy + 2.0 * (v2y + v3y) + v4y),
        z + h6 * (vz + 2.0 * (v2z + v3z) + v4z),
        vx + h6 * (a1x + 2.0 * (a2x + a3x) + a4x),
        vy + h6 * (a1y + 2.0 * (a2y + a3y) + a4y),
        vz + h6 * (a1z + 2.0 * (a2z + a3z) + a4z),
        wx * fw,
        wy * fw,
        wz * fw,
    )


def event_time(s0: Components, s1: Components, h, index: int, target, iterations: int = 2):
    """Time tau in [0, h] at which position component `index` (0, 1, 2) equals `target`.

    s0 and s1 are the states at the ends of one RK4 step of length h, on opposite sides of
    the target. The component is a cubic Hermite curve through both ends (values and
    velocities), accurate to O(h^5) like the step itself; its root is found by Newton's
    method from the linear interpolation (two iterations: the start is already within ~1e-3
    of the step, and Newton squares the error). Branch-free: runs on floats and on arrays alike;
    `target` may be an array too.
    """
    g0, g1 = s0[index] - target, s1[index] - target
    d0, d1 = h * s0[index + 3], h * s1[index + 3]
    sigma = g0 / (g0 - g1)
    for _ in range(iterations):
        q = sigma * sigma
        value = (
            (2.0 * q * sigma - 3.0 * q + 1.0) * g0
            + (q * sigma - 2.0 * q + sigma) * d0
            + (3.0 * q - 2.0 * q * sigma) * g1
            + (q * sigma - q) * d1
        )
        slope = (6.0 * q - 6.0 * sigma) * (g0 - g1) + (3.0 * q - 4.0 * sigma + 1.0) * d0 + (3.0 * q - 2.0 * sigma) * d1
        sigma = sigma - value / slope
    return sigma * h


def event_state(s0: Components, tau, index: int, target, c: Coefficients):
    """(tau, state) at an event found by event_time within the step from s0: the partial RK4
    step to tau, with tau polished by one Newton step on that partial step itself, so the
    event's component equals `target` to ~1e-10 at any step size (the cubic alone is off by
    micrometres at a 50 ms step). Branch-free like event_time; index and target may be arrays
    (per ball) when the components are."""
    se = rk4_step(s0, tau, c)
    if isinstance(index, int):
        rate = se[index + 3]
        if rate == 0.0:  # a grazing root: the cubic's answer stands
            return tau, se
        tau = tau - (se[index] - target) / rate
        return tau, rk4_step(s0, tau, c)
    value = np.where(index == IZ, se[IZ], se[IY])
    rate = np.where(index == IZ, se[IZ + 3], se[IY + 3])
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(rate != 0.0, tau - (value - target) / rate, tau)
    return tau, rk4_step(s0, tau, c)


def components(state: BallState) -> Components:
    """The state as nine Python floats."""
    return (*map(float, state.p), *map(float, state.v), *map(float, state.w))  # type: ignore[return-value]


def state_of(t: float, s: Components) -> BallState:
    """A BallState from components (floats or 0-d values)."""
    return BallState(float(t), np.array(s[0:3], float), np.array(s[3:6], float), np.array(s[6:9], float))
