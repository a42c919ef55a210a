"""Ball-racket impact: forward (racket -> outgoing ball) and inverse (wanted ball -> racket).

The rubber is a plane with unit normal n moving with the racket's velocity v_racket; the
contact law is the rigid model with friction of Nakashima et al. 2010 (contact.py) with the
rubber's restitution e(|u_n|) falling with the normal impact speed (config table).
The inverse takes the racket velocity along its normal, v_racket = s n (the usual choice
when the stroke is a push along the face normal): three unknowns (n on the sphere, s) for
the three components of the wanted outgoing velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import root

from ttbot.errors import PlanningRefusal
from ttbot.physics.contact import impact, impact_floats
from ttbot.physics.model import BallParams, RacketParams
from ttbot.physics.newton3 import Vec3, newton_broyden

NEWTON_ITERATIONS = 8  # Newton-Broyden steps before starting afresh (then scipy's hybrid method)
FD_STEP = 1e-7  # finite-difference step of the unknowns (normal offsets, speed [m/s])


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
        e = params.restitution_at(norm / 2.0)
        for _ in range(3):  # e depends on the normal speed |u_n| = |dv| / (1 + e)
            e = params.restitution_at(norm / (1.0 + e))
        (t1, t2), x0, jac0 = _tangent_basis(n_ref), np.array([0.0, 0.0, float(v_in @ n_ref) + norm / (1.0 + e)]), None

    n0, n1, n2 = map(float, n_ref)
    t10, t11, t12 = map(float, t1)
    t20, t21, t22 = map(float, t2)
    v_in_f, w_in_f, v_out_f = tuple(map(float, v_in)), tuple(map(float, w_in)), tuple(map(float, v_out))
    friction, radius = params.friction, ball.radius_m

    def normal(x: Vec3) -> Vec3:
        nx, ny, nz = n0 + x[0] * t10 + x[1] * t20, n1 + x[0] * t11 + x[1] * t21, n2 + x[0] * t12 + x[1] * t22
        norm = math.sqrt(nx * nx + ny * ny + nz * nz)
        return (nx / norm, ny / norm, nz / norm)

    def outgoing(x: Vec3) -> tuple[Vec3, Vec3]:
        """hit() of the racket x in floats: (v - v_out, w) of the ball leaving it."""
        n = normal(x)
        s = x[2]
        v_racket = (s * n[0], s * n[1], s * n[2])
        u_n = (v_in_f[0] - v_racket[0]) * n[0] + (v_in_f[1] - v_racket[1]) * n[1] + (v_in_f[2] - v_racket[2]) * n[2]
        out = impact_floats(v_in_f, w_in_f, n, v_racket, params.restitution_at(abs(u_n)), friction, radius)
        v, w = (v_in_f, w_in_f) if out is None else out
        return (v[0] - v_out_f[0], v[1] - v_out_f[1], v[2] - v_out_f[2]), w

    jac0_f = None if jac0 is None else tuple(map(tuple, np.asarray(jac0, float).tolist()))
    x0_f = tuple(map(float, x0))
    found = newton_broyden(outgoing, x0_f, jac0_f, 0.1 * tol_mps, NEWTON_ITERATIONS, FD_STEP)  # type: ignore[arg-type]
    if found is None and jac0 is not None:
        found = newton_broyden(outgoing, x0_f, None, 0.1 * tol_mps, NEWTON_ITERATIONS, FD_STEP)  # type: ignore[arg-type]
    if found is None:
        x = root(lambda x: outgoing(tuple(x))[0], x0, method="hybr", options={"xtol": 1e-13}).x
        found = tuple(map(float, x)), *outgoing(tuple(x)), None
    x, miss, w_out, jac = found
    n = np.array(normal(x))
    cmd = RacketCommand(normal=n, velocity=x[2] * n)
    if max(map(abs, miss)) > tol_mps or float((v_in - cmd.velocity) @ cmd.normal) >= 0.0:
        detail = f"no racket motion gives v_out (miss {np.linalg.norm(miss):.3g} m/s)"
        raise PlanningRefusal("racket_unsolvable", detail)
    return RacketFit(cmd, np.array(w_out), n_ref, (t1, t2), np.array(x), None if jac is None else np.array(jac))
