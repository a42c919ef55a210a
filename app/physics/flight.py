"""Ball flight with drag, a lift that saturates with the spin, and spin decay, by fixed-step RK4.

Model (paper-notes "Physical facts"; Nakashima et al. 2010, eq. 1, with a saturating lift):
    dp/dt = v
    dv/dt = g - k_d |v| v + k_m (w x v) / (1 + S / S_half),   S = r |w x v| / |v|^2
    dw/dt = -k_w w                      (spin decay, exponential)
The lift is 0.5 rho A C_L(S) |v|^2 along w x v with C_L(S) = C_L,max S / (S + S_half): linear
Magnus (slope k_m) at low spin parameter S, bounded at high S, as sports-ball aerodynamics
measures it. k_m and S_half are fitted on recorded flights with measured spins (docs/design/tracking.md).

`rk4_step` is written on the nine state components with plain arithmetic only, so the same
function steps one ball held in Python floats (fast for one ball: no numpy call overhead)
and a batch held in numpy arrays of shape (N,). The spin equation is linear, so its RK4
stages are scalar factors of w.

`rk4_run` writes the stages out (no call of _acc, the coefficients out of the loop): a
12-step rollout on floats in 26-37 us (quiet to loaded host) against 60 us through _acc. It
keeps no path, only the step that crosses a plane: a shot asks where its accepted rollout
passes the net, and finding that on every rollout (its event time and partial step, 8-13 us)
was a fifth of a rollout's cost, wasted on the two in three that Newton's method discards.
Batching the planner's few rollouts in numpy does not pay: a step of rk4_step on arrays costs
about 135 us whatever N up to 100, against 3-5 us for one ball in floats, so numpy wins only
from about 30 balls a step, and a plan's shots are chains of one or four (Newton, differences).
The planner's shots run this function compiled by numba (flight_jit.py: numba.njit of rk4_run
itself, no fastmath, libm's pow for `** 0.5`; the same bits on 100,000 random rollouts and
2,400 plans), 4 us a rollout against 26-37 us: a plan's median 1.14-1.29 ms against 1.84-2.04
ms (p90 1.46-2.30 against 2.36-3.17), six pairs interleaved on a loaded host. Why only there:
numba is 208 MB installed (llvmlite 173 MB), 0.4-0.6 s of import and 0.1 s to load the cached
kernel (1.1-1.4 s to compile it without the cache), and 100 MB more resident in each process
that imports it (32 MB private, 68 MB of shared library pages); so a Planner imports it when it
is made, and the CLI's other commands, the zygote and the other services never do. Everything
else (the tracker, the simulated world, the batches of arrays) steps here in Python.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from ttbot.physics.model import BallParams, BallState

Components = tuple[Any, Any, Any, Any, Any, Any, Any, Any, Any]  # x, y, z, vx, vy, vz, wx, wy, wz

IX, IY, IZ = 0, 1, 2  # indices of the position components in a Components tuple
TINY_SPEED2 = 1e-12  # [m^2/s^2] keeps S finite for a ball at rest


class Coefficients(NamedTuple):
    """The flight model's constants in the form rk4_step uses."""

    k_d: float  # drag [1/m]
    k_m: float  # Magnus at low spin [1/rad]
    k_w: float  # spin decay [1/s]
    g: float  # gravity magnitude [m/s^2]
    r_s: float  # radius / S_half [m]: S / S_half = r_s |w x v| / |v|^2

    @staticmethod
    def of(ball: BallParams) -> Coefficients:
        return Coefficients(
            ball.k_d, ball.k_m, ball.spin_decay_per_s, ball.gravity_mps2, ball.radius_m / ball.lift_saturation_s
        )


def lift_factor(cx, cy, cz, speed2, c: Coefficients):
    """k_m / (1 + S / S_half) for c = w x v and |v|^2 = speed2 (floats or arrays)."""
    # C_L(S) = C_L,max S / (S + S_half): the form of Goodwill, Chin & Haake 2004 (J Wind Eng Ind Aerod 92), 1/(2 + 1/S)
    return c.k_m / (1.0 + c.r_s * (cx * cx + cy * cy + cz * cz) ** 0.5 / (speed2 + TINY_SPEED2))


def _acc(vx, vy, vz, wx, wy, wz, c: Coefficients):
    # a = g - k_d |v| v + k_m (w x v) / (1 + S / S_half)
    speed2 = vx * vx + vy * vy + vz * vz
    kv = -c.k_d * speed2**0.5
    cx, cy, cz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx
    m = lift_factor(cx, cy, cz, speed2, c)
    return (kv * vx + m * cx, kv * vy + m * cy, kv * vz + m * cz - c.g)


def rk4_step(s: Components, h, c: Coefficients) -> Components:
    """One classical RK4 step of length h [s] (a float, or an array matching the components)."""
    return rk4_run(s, h, 1, c)[0]


def rk4_run(s: Components, h, n: int, c: Coefficients, plane_y: float | None = None):
    """The state after n classical RK4 steps of length h [s] from s, and the ends (start, end)
    of the last step that crosses the plane y = plane_y (None: no plane, or no step crossed it).

    _acc written out in each stage, the coefficients and the spin factors taken out of the
    loop: on Python floats a step costs about 0.7 of four calls of _acc (the planner's shots
    are rollouts of a dozen steps, thirty a plan); arrays step the same way (without a plane).
    Only the crossing step is kept, not the path: a shot's caller asks where the ball passes
    the net of its last rollout alone.
    """
    k_d, k_m, k_w, g, r_s = c
    a = k_w * h
    f2 = 1.0 - 0.5 * a
    f3 = 1.0 - 0.5 * a * f2
    f4 = 1.0 - a * f3
    hh = 0.5 * h
    h6 = h / 6.0
    fw = 1.0 - a * (1.0 + 2.0 * f2 + 2.0 * f3 + f4) / 6.0
    crossing = None
    x, y, z, vx, vy, vz, wx, wy, wz = s
    for _ in range(n):
        # each stage: a = g - k_d |v| v + k_m (w x v) / (1 + S / S_half), lift_factor's form
        sp2 = vx * vx + vy * vy + vz * vz
        kv = -k_d * sp2**0.5
        cx, cy, cz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx
        m = k_m / (1.0 + r_s * (cx * cx + cy * cy + cz * cz) ** 0.5 / (sp2 + TINY_SPEED2))
        a1x, a1y, a1z = kv * vx + m * cx, kv * vy + m * cy, kv * vz + m * cz - g
        v2x, v2y, v2z = vx + hh * a1x, vy + hh * a1y, vz + hh * a1z
        ux, uy, uz = wx * f2, wy * f2, wz * f2
        sp2 = v2x * v2x + v2y * v2y + v2z * v2z
        kv = -k_d * sp2**0.5
        cx, cy, cz = uy * v2z - uz * v2y, uz * v2x - ux * v2z, ux * v2y - uy * v2x
        m = k_m / (1.0 + r_s * (cx * cx + cy * cy + cz * cz) ** 0.5 / (sp2 + TINY_SPEED2))
        a2x, a2y, a2z = kv * v2x + m * cx, kv * v2y + m * cy, kv * v2z + m * cz - g
        v3x, v3y, v3z = vx + hh * a2x, vy + hh * a2y, vz + hh * a2z
        ux, uy, uz = wx * f3, wy * f3, wz * f3
        sp2 = v3x * v3x + v3y * v3y + v3z * v3z
        kv = -k_d * sp2**0.5
        cx, cy, cz = uy * v3z - uz * v3y, uz * v3x - ux * v3z, ux * v3y - uy * v3x
        m = k_m / (1.0 + r_s * (cx * cx + cy * cy + cz * cz) ** 0.5 / (sp2 + TINY_SPEED2))
        a3x, a3y, a3z = kv * v3x + m * cx, kv * v3y + m * cy, kv * v3z + m * cz - g
        v4x, v4y, v4z = vx + h * a3x, vy + h * a3y, vz + h * a3z
        ux, uy, uz = wx * f4, wy * f4, wz * f4
        sp2 = v4x * v4x + v4y * v4y + v4z * v4z
        kv = -k_d * sp2**0.5
        cx, cy, cz = uy * v4z - uz * v4y, uz * v4x - ux * v4z, ux * v4y - uy * v4x
        m = k_m / (1.0 + r_s * (cx * cx + cy * cy + cz * cz) ** 0.5 / (sp2 + TINY_SPEED2))
        a4x, a4y, a4z = kv * v4x + m * cx, kv * v4y + m * cy, kv * v4z + m * cz - g
        x, y, z = (
            x + h6 * (vx + 2.0 * (v2x + v3x) + v4x),
            y + h6 * (vy + 2.0 * (v2y + v3y) + v4y),
            z + h6 * (vz + 2.0 * (v2z + v3z) + v4z),
        )
        vx, vy, vz = (
            vx + h6 * (a1x + 2.0 * (a2x + a3x) + a4x),
            vy + h6 * (a1y + 2.0 * (a2y + a3y) + a4y),
            vz + h6 * (a1z + 2.0 * (a2z + a3z) + a4z),
        )
        wx, wy, wz = wx * fw, wy * fw, wz * fw
        s1 = (x, y, z, vx, vy, vz, wx, wy, wz)
        if plane_y is not None and ((s[1] - plane_y) * (y - plane_y) < 0.0 or (y == plane_y and s[1] != plane_y)):
            crossing = (s, s1)
        s = s1
    return s, crossing


class Gap(NamedTuple):
    """An event surface: the plane a . p = b with a unit normal a; gap(s) = a . p - b is the
    signed distance of the ball's centre from it. Floats, or arrays (one surface per ball)."""

    ax: Any
    ay: Any
    az: Any
    b: Any

    @staticmethod
    def plane_y(y) -> Gap:
        """The plane y = const (the net's, a hitting plane)."""
        return Gap(0.0, 1.0, 0.0, y)

    def of(self, s: Components):
        return self.ax * s[0] + self.ay * s[1] + self.az * s[2] - self.b

    def rate(self, s: Components):
        return self.ax * s[3] + self.ay * s[4] + self.az * s[5]


def event_time(s0: Components, s1: Components, h, gap: Gap, iterations: int = 2):
    """Time tau in [0, h] at which the ball reaches the surface `gap` (gap.of(s) = 0).

    s0 and s1 are the states at the ends of one RK4 step of length h, on opposite sides of
    the surface. The gap is a cubic Hermite curve through both ends (values and rates),
    accurate to O(h^5) like the step itself; its root is found by Newton's method from the
    linear interpolation (two iterations: the start is already within ~1e-3 of the step, and
    Newton squares the error). Branch-free: runs on floats and on arrays alike.
    """
    g0, g1 = gap.of(s0), gap.of(s1)
    d0, d1 = h * gap.rate(s0), h * gap.rate(s1)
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


def event_state(s0: Components, tau, gap: Gap, c: Coefficients):
    """(tau, state) at an event found by event_time within the step from s0: the partial RK4
    step to tau, with tau polished by one Newton step on that partial step itself, so the
    gap is zero to ~1e-10 m at any step size (the cubic alone is off by micrometres at a
    50 ms step). Branch-free like event_time; the gap may hold arrays (per ball)."""
    se = rk4_step(s0, tau, c)
    rate = gap.rate(se)
    if not isinstance(rate, np.ndarray):
        if rate == 0.0:  # a grazing root: the cubic's answer stands
            return tau, se
        tau = tau - gap.of(se) / rate
        return tau, rk4_step(s0, tau, c)
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(rate != 0.0, tau - gap.of(se) / rate, tau)
    return tau, rk4_step(s0, tau, c)


def components(state: BallState) -> Components:
    """The state as nine Python floats."""
    return (*map(float, state.p), *map(float, state.v), *map(float, state.w))  # type: ignore[return-value]


def state_of(t: float, s: Components) -> BallState:
    """A BallState from components (floats or 0-d values)."""
    return BallState(float(t), np.array(s[0:3], float), np.array(s[3:6], float), np.array(s[6:9], float))
