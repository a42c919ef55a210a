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

from ttbot.errors import PlanningRefusal
from ttbot.physics.contact import impact
from ttbot.physics.model import BallParams, RacketParams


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


@dataclass(frozen=True)
class RacketFit:
    """A solved R_h with the outgoing spin it gives, and the solver's state for a warm start.

    The unknowns x are offsets of the normal along the tangent basis (t1, t2) of a reference
    normal n_ref, and the racket speed along the normal; jac is d v_out / d x at x.
    """

    command: RacketCommand
    w_out: np.ndarray  # outgoing spin [rad/s]
    n_ref: np.ndarray
    basis: tuple[np.ndarray, np.ndarray]
    x: np.ndarray
    jac: np.ndarray | None  # None: measure it afresh


def solve_racket(
    v_in: np.ndarray,
    w_in: np.ndarray,
    v_out: np.ndarray,
    params: RacketParams,
    ball: BallParams,
    tol_mps: float = 1e-6,
    guess: RacketFit | None = None,
) -> RacketFit:
    """Racket normal and velocity (along the normal) that turn (v_in, w_in) into v_out.

    Starts from the frictionless answer (the impulse is along n, so n is along v_out - v_in)
    and solves the full model by Newton-Broyden steps. From a `guess` (the fit of a nearly
    equal problem) it starts at its answer with its Jacobian, so a few steps and no finite
    differences suffice; it falls back to fresh differences, then to scipy's hybrid Powell method.
    Raises PlanningRefusal when no racket motion produces v_out.
    """
    dv = v_out - v_in
    norm = float(np.linalg.norm(dv))
    if norm < 1e-9:
        raise PlanningRefusal("no_impact", "the wanted outgoing velocity equals the incoming one")
    if guess is not None:
        n_ref, (t1, t2), x0, jac0 = guess.n_ref, guess.basis, guess.x, guess.jac
    else:
        n_ref = dv / norm
        e = float(params.restitution(norm / 2.0))
        for _ in range(3):  # e depends on the normal speed |u_n| = |dv| / (1 + e)
            e = float(params.restitution(norm / (1.0 + e)))
        (t1, t2), x0, jac0 = _tangent_basis(n_ref), np.array([0.0, 0.0, float(v_in @ n_ref) + norm / (1.0 + e)]), None

    def command(x: np.ndarray) -> RacketCommand:
        n = n_ref + x[0] * t1 + x[1] * t2
        n = n / np.linalg.norm(n)
        return RacketCommand(normal=n, velocity=x[2] * n)

    def outgoing(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v, w = hit(v_in, w_in, command(x), params, ball)
        return v - v_out, w

    found = _newton_broyden(outgoing, x0, tol_mps, jac0)
    if found is None and jac0 is not None:
        found = _newton_broyden(outgoing, x0, tol_mps, None)
    if found is None:
        x = root(lambda x: outgoing(x)[0], x0, method="hybr", options={"xtol": 1e-13}).x
        found = x, *outgoing(x), None
    x, miss, w_out, jac = found
    cmd = command(x)
    if float(np.max(np.abs(miss))) > tol_mps or float((v_in - cmd.velocity) @ cmd.normal) >= 0.0:
        detail = f"no racket motion gives v_out (miss {np.linalg.norm(miss):.3g} m/s)"
        raise PlanningRefusal("racket_unsolvable", detail)
    return RacketFit(cmd, w_out, n_ref, (t1, t2), x, jac)


def _newton_broyden(outgoing, x: np.ndarray, tol: float, jac: np.ndarray | None, iterations: int = 8):
    """Newton steps on outgoing(x) = (residual, spin) with a Jacobian (finite differences when
    jac is None) kept up to date by Broyden's update; (x, residual, spin, Jacobian) when they
    converge, else None (the caller starts afresh or falls back to scipy's hybrid method)."""
    r, w = outgoing(x)
    if jac is None:
        jac = np.empty((3, 3))
        for k in range(3):
            dx = np.zeros(3)
            dx[k] = 1e-7
            jac[:, k] = (outgoing(x + dx)[0] - r) / 1e-7
    else:
        jac = np.array(jac, float)
    for _ in range(iterations):
        if np.max(np.abs(r)) < 0.1 * tol:
            return x, r, w, jac
        try:
            step = -np.linalg.solve(jac, r)
        except np.linalg.LinAlgError:  # a degenerate direction: let the caller start afresh
            return None
        x = x + step
        r_new, w = outgoing(x)
        jac += np.outer(r_new - r - jac @ step, step) / (step @ step)
        r = r_new
    return (x, r, w, jac) if np.max(np.abs(r)) < 0.1 * tol else None
