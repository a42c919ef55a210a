"""Ball-racket impact: forward (racket -> outgoing ball) and inverse (wanted ball -> racket).

The rubber is a plane with unit normal n moving with the racket's velocity v_racket; the
contact law is the rigid model with friction of Nakashima et al. 2010 (contact.py) with the
rubber's restitution e(|u_n|) falling with the normal impact speed (config table).
The inverse takes the racket velocity along its normal, v_racket = s n (the usual choice
when the stroke is a push along the face normal): three unknowns (n on the sphere, s) for
the three components of the wanted outgoing velocity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import root

from app.errors import PlanningRefusal
from app.physics.contact import impact
from app.physics.model import BallParams, RacketParams


@dataclass(frozen=True)
class RacketCommand:
    """The paper's R_h: racket face normal (unit, world frame) and racket velocity [m/s]."""

    normal: np.ndarray
    velocity: np.ndarray

    @property
    def speed(self) -> float:
        return float(self.velocity @ self.normal)


def hit(
    v_in: np.ndarray, w_in: np.ndarray, racket: RacketCommand, params: RacketParams, ball: BallParams
) -> tuple[np.ndarray, np.ndarray]:
    """Outgoing (v_out, w_out) of the ball after the racket impact (forward model)."""
    u_n = float((v_in - racket.velocity) @ racket.normal)
    e = params.restitution(abs(u_n))
    return impact(v_in, w_in, racket.normal, racket.velocity, e, params.friction, ball.radius_m)


def _tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(n, t1)


def solve_racket(
    v_in: np.ndarray,
    w_in: np.ndarray,
    v_out: np.ndarray,
    params: RacketParams,
    ball: BallParams,
    tol_mps: float = 1e-7,
    guess: RacketCommand | None = None,
) -> RacketCommand:
    """Racket normal and velocity (along the normal) that turn (v_in, w_in) into v_out.

    Starts from the frictionless answer (the impulse is along n, so n is along v_out - v_in)
    and solves the full model by Newton-Broyden steps (a few suffice, more so from a `guess`: the
    answer for a nearly equal problem), falling back to scipy's hybrid Powell method.
    Raises PlanningRefusal when no racket motion produces v_out.
    """
    dv = v_out - v_in
    norm = float(np.linalg.norm(dv))
    if norm < 1e-9:
        raise PlanningRefusal("no_impact", "the wanted outgoing velocity equals the incoming one")
    n0 = dv / norm
    e = float(params.restitution(norm / 2.0))
    for _ in range(3):  # e depends on the normal speed |u_n| = |dv| / (1 + e)
        e = float(params.restitution(norm / (1.0 + e)))
    s0 = float(v_in @ n0) + norm / (1.0 + e)
    if guess is not None:
        n0, s0 = guess.normal, guess.speed
    t1, t2 = _tangent_basis(n0)

    def command(x: np.ndarray) -> RacketCommand:
        n = n0 + x[0] * t1 + x[1] * t2
        n = n / np.linalg.norm(n)
        return RacketCommand(normal=n, velocity=x[2] * n)

    def residual(x: np.ndarray) -> np.ndarray:
        return hit(v_in, w_in, command(x), params, ball)[0] - v_out

    x = _newton_broyden(residual, np.array([0.0, 0.0, s0]), tol_mps)
    if x is None:
        x = root(residual, np.array([0.0, 0.0, s0]), method="hybr", options={"xtol": 1e-13}).x
    cmd = command(x)
    miss = float(np.linalg.norm(residual(x)))
    if miss > tol_mps or float((v_in - cmd.velocity) @ cmd.normal) >= 0.0:
        raise PlanningRefusal("racket_unsolvable", f"no racket motion gives v_out (miss {miss:.3g} m/s)")
    return cmd


def _newton_broyden(residual, x: np.ndarray, tol: float, iterations: int = 8) -> np.ndarray | None:
    """Newton steps with a finite-difference Jacobian kept up to date by Broyden's update;
    None if they do not converge (the caller falls back to scipy's hybrid method)."""
    r = residual(x)
    jac = np.empty((3, 3))
    for k in range(3):
        dx = np.zeros(3)
        dx[k] = 1e-7
        jac[:, k] = (residual(x + dx) - r) / 1e-7
    for _ in range(iterations):
        if np.max(np.abs(r)) < 0.1 * tol:
            return x
        step = -np.linalg.solve(jac, r)
        x = x + step
        r_new = residual(x)
        jac += np.outer(r_new - r - jac @ step, step) / (step @ step)
        r = r_new
    return x if np.max(np.abs(r)) < 0.1 * tol else None
