"""Inverse ballistics: the outgoing velocity that lands a return on a wanted point.

A return from the hit point p_hit must reach the table (ball centre one radius over the surface) at the
landing point (x, y) on the opponent's half. Three equations, three unknowns v_out, and one
free degree of freedom chosen by the caller: the flight time T, or the clearance over the net.

For a fixed T the flight model is shot with Newton's method (Jacobian by finite differences
once, then Broyden updates: the flow map is smooth and nearly linear in v_out). With a clearance margin,
T is the root of clearance(T) = margin (Brent). The landing point's Jacobian with respect to
v_out follows from the fixed-T Jacobian, correcting for the change of the landing time:
    dP_xy/dv = J_xy - v_xy (J_z / v_z)        (at the contact: dz = v_z dT + J_z dv = 0, a level table)
The Newton-Broyden iteration runs on floats (newton3.py: numpy's per-call cost on (3,) arrays
was a fifth of a plan), and a cold shot's differences reuse the rollout at the first guess.
A rollout keeps only its step across the net's plane; the height there is found for the
accepted shot alone (Shot.net_height): of a cold plan's 24.5 rollouts 6.85 are accepted shots,
and the 8-13 us of the crossing on each of the others was 7-12 % of a plan (the same bits).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.optimize import brentq

from ttbot.errors import PlanningRefusal
from ttbot.physics.flight import IX, IZ, Coefficients, Gap, event_time, rk4_run, rk4_step
from ttbot.physics.model import PhysicsParams
from ttbot.physics.newton3 import Vec3, fd_jacobian, newton_broyden
from ttbot.physics.table import contact_z, on_table, surface_z

FD_STEP_MPS = 1e-5  # finite-difference step of the shooting Jacobian [m/s]
SHOOT_TOL_M = 1e-6  # landing point reached to this [m]: below the integrator's own 5e-6 m
SHOOT_MAX_ITER = 30
NET_PLANE = Gap.plane_y(0.0)
Rollout = Callable[..., tuple]  # flight.rk4_run, or the same function compiled (flight_jit.rk4_run_compiled)


@dataclass(frozen=True)
class ReturnSolution:
    """A solved return: outgoing velocity, flight time to the table, clearance over the net.

    net_clearance_m: height of the ball's lowest point over the net's tape as it crosses y = 0.
    jacobian: (2, 3) derivative of the landing point (x, y) [m] with respect to v_out [m/s].
    v_land: velocity at the landing point [m/s].
    A solution may warm-start the next solve for nearly the same return (a slightly different
    outgoing spin): its v_out is the first guess and its j3 the Jacobian, so the finite
    differences are skipped and the Jacobians are carried by Broyden's updates.
    """

    v_out: np.ndarray
    flight_time_s: float
    net_clearance_m: float
    jacobian: np.ndarray
    v_land: np.ndarray
    j3: np.ndarray  # (3, 3) derivative of the position at the flight time with respect to v_out


class Shot(NamedTuple):
    """The floats a shot's rollouts share: hit point and outgoing spin, steps, coefficients, and
    the rollout's kernel (rk4_run's signature)."""

    p0: tuple[float, float, float]
    w0: tuple[float, float, float]
    h: float  # step [s]: the flight time in n equal steps of at most dt
    n: int
    c: Coefficients
    run: Rollout

    @staticmethod
    def of(p0: np.ndarray, w0: np.ndarray, duration_s: float, physics: PhysicsParams, run: Rollout) -> Shot:
        n = max(1, int(np.ceil(duration_s / physics.integration.dt_s - 1e-9)))
        p, w = tuple(map(float, p0)), tuple(map(float, w0))
        return Shot(p, w, duration_s / n, n, Coefficients.of(physics.ball), run)  # type: ignore[arg-type]

    def rollout(self, v0: Vec3, net: bool = True):
        """Free flight of v0 for exactly the flight time: (final components, the ends of the
        step that crosses the net's plane y = 0, or None; always None when not net)."""
        return self.run((*self.p0, *v0, *self.w0), self.h, self.n, self.c, 0.0 if net else None)

    def net_height(self, crossing, physics: PhysicsParams) -> float:
        """Height of the centre over the table's surface as a rollout crosses the net's plane
        (its crossing step from rollout; nan if it never does)."""
        if crossing is None:
            return np.nan
        s, s1 = crossing
        at_net = rk4_step(s, event_time(s, s1, self.h, NET_PLANE), self.c)
        return at_net[IZ] - surface_z(at_net[IX], 0.0, physics.table)


def _shoot(shot: Shot, target, T, physics, guess=None, jac=None):
    """v_out reaching `target` at time T, the (Broyden-updated) fixed-T Jacobian there, and the
    rollout of v_out (final components, net crossing step) so that no caller repeats it."""
    g = np.array([0.0, 0.0, -physics.ball.gravity_mps2])
    v = (target - np.array(shot.p0) - 0.5 * g * T * T) / T if guess is None else guess
    tx, ty, tz = map(float, target)

    def miss(v: Vec3):
        flight = shot.rollout(v)
        s = flight[0]
        return (s[0] - tx, s[1] - ty, s[2] - tz), flight

    jac_f = None if jac is None else tuple(map(tuple, np.asarray(jac, float).tolist()))
    found = newton_broyden(miss, tuple(map(float, v)), jac_f, SHOOT_TOL_M, SHOOT_MAX_ITER, FD_STEP_MPS)  # type: ignore[arg-type]
    if found is None:
        raise PlanningRefusal("no_solution", f"shooting did not converge for flight time {T:.3f} s")
    v, _, flight, jac = found
    return np.array(v), np.array(jac), flight


def _jacobian(shot: Shot, v0, base: np.ndarray) -> np.ndarray:
    """Finite-difference derivative of the position at T with respect to v0 (base: the position at v0)."""

    def position(v: Vec3):
        return shot.rollout(v, net=False)[0][:3], None

    return np.array(fd_jacobian(position, tuple(map(float, v0)), tuple(map(float, base)), FD_STEP_MPS))  # type: ignore[arg-type]


def _solution(shot: Shot, v0, T, physics, j3, flight) -> ReturnSolution:
    """The solution of the shot v0 with its rollout `flight` (j3 None: without a fixed-T Jacobian yet)."""
    s, crossing = flight
    clearance = float(shot.net_height(crossing, physics) - physics.ball.radius_m - physics.table.net_height_m)
    j3 = _jacobian(shot, v0, np.array(s[:3])) if j3 is None else j3
    v_land = np.array(s[3:6])
    if v_land[2] >= 0.0:
        raise PlanningRefusal("no_solution", "the ball would rise through the table at the landing point")
    jac = j3[:2] - np.outer(v_land[:2], j3[2]) / v_land[2]
    return ReturnSolution(v_out=v0, flight_time_s=T, net_clearance_m=clearance, jacobian=jac, v_land=v_land, j3=j3)


def solve_return(
    p_hit: np.ndarray,
    p_land_xy: np.ndarray,
    physics: PhysicsParams,
    *,
    w_out: np.ndarray | None = None,
    flight_time_s: float | None = None,
    net_clearance_m: float | None = None,
    flight_time_range_s: tuple[float, float] = (0.15, 1.2),
    warm: ReturnSolution | None = None,
    rollout: Rollout = rk4_run,
) -> ReturnSolution:
    """Outgoing velocity from p_hit [m] landing at p_land_xy = (x, y) [m] on the opponent's half.

    Give exactly one of flight_time_s (time to the table) or net_clearance_m (margin of the
    ball over the tape). w_out is the spin the ball leaves the racket with [rad/s]. Raises
    PlanningRefusal with a reason ("target_off_table", "below_table", "net", "no_solution").
    rollout: the kernel of the shot's rollouts (the planner's is rk4_run compiled: the same bits).
    """
    if (flight_time_s is None) == (net_clearance_m is None):
        raise ValueError("give exactly one of flight_time_s or net_clearance_m")
    p0 = np.asarray(p_hit, float)
    w0 = np.zeros(3) if w_out is None else np.asarray(w_out, float)
    x, y = map(float, p_land_xy)
    r = physics.ball.radius_m
    if not (y > 0.0 and on_table(x, y, physics.table)):
        raise PlanningRefusal("target_off_table", f"({x:.3f}, {y:.3f}) m is not on the opponent's half")
    if p0[2] <= contact_z(p0[0], p0[1], physics.table, physics.ball):
        raise PlanningRefusal("below_table", f"hit height {p0[2]:.3f} m is at or below the table surface")
    target = np.array([x, y, contact_z(x, y, physics.table, physics.ball)])
    if flight_time_s is not None:
        shot = Shot.of(p0, w0, flight_time_s, physics, rollout)
        if warm is not None and warm.flight_time_s == flight_time_s:
            v0, j3, flight = _shoot(shot, target, flight_time_s, physics, warm.v_out, warm.j3)
        else:
            v0, _, flight = _shoot(shot, target, flight_time_s, physics)
            j3 = None  # a cold shot's Broyden Jacobian is true only along its steps: measure it at v0
        sol = _solution(shot, v0, flight_time_s, physics, j3, flight)
        if sol.net_clearance_m < 0.0:
            raise PlanningRefusal(
                "net", f"a {flight_time_s:.3f} s return passes {-sol.net_clearance_m:.3f} m under the tape"
            )
        return sol
    margin = float(net_clearance_m)  # type: ignore[arg-type]
    guess: list[np.ndarray] = [] if warm is None else [warm.v_out]

    def excess(T: float) -> float:
        shot = Shot.of(p0, w0, T, physics, rollout)
        v0, _, (_, crossing) = _shoot(shot, target, T, physics, guess[-1] if guess else None)
        guess.append(v0)
        return float(shot.net_height(crossing, physics) - r - physics.table.net_height_m - margin)

    t_lo, t_hi = flight_time_range_s
    hi = excess(t_hi)
    if hi < 0.0:
        raise PlanningRefusal("net", f"no return within {t_hi:.2f} s clears the net by {margin:.3f} m")
    lo = excess(t_lo)
    T = t_lo if lo >= 0.0 else brentq(excess, t_lo, t_hi, xtol=1e-9)
    shot = Shot.of(p0, w0, T, physics, rollout)
    v0, _, flight = _shoot(shot, target, T, physics, guess[-1])
    return _solution(shot, v0, T, physics, None, flight)
