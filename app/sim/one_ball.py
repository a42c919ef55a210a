"""One ball, start to finish, on the nominal physics model: the foundation's end-to-end demo.

A real incoming ball is flown to the hitting plane (P_rein), a return to the opponent's most
comfortable point is solved by inverse ballistics and the inverse racket model, the racket
impact is applied with the forward model, and the return is flown to its landing point.
The strategy engine replaces the fixed target and the services replace this one function.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.config.sections import Config
from app.errors import PlanningRefusal
from app.physics.ballistics import ReturnSolution, solve_return
from app.physics.model import BallState
from app.physics.prediction import landing, plane_crossing
from app.physics.racket import RacketCommand, hit, solve_racket

SPIN_ITERATIONS = 20  # v_out depends on the outgoing spin, which depends on the racket
SPIN_TOL_RADPS = 1e-6


@dataclass(frozen=True)
class OneBall:
    """What happened to one ball. `refusal` is set (and the rest partly empty) when no return."""

    p_rein: BallState | None
    target: np.ndarray
    solution: ReturnSolution | None = None
    racket: RacketCommand | None = None
    landed: BallState | None = None
    end: str = ""
    refusal: str = ""

    @property
    def error_m(self) -> float:
        """Distance of the landing point from the target [m] (nan when it did not land)."""
        if self.landed is None or self.end != "landed":
            return float("nan")
        return float(np.linalg.norm(self.landed.p[:2] - self.target[:2]))


def plan_racket(p_rein: BallState, target: np.ndarray, cfg: Config) -> tuple[ReturnSolution, RacketCommand]:
    """Nominal return of the ball at P_rein to `target` (world, m): V_out and R_h."""
    mode, physics = cfg.mode, cfg.physics
    free = (
        {"flight_time_s": mode.flight_time_s}
        if mode.return_free_dof == "flight_time"
        else {"net_clearance_m": mode.net_clearance_m}
    )
    w_out = np.zeros(3)
    for _ in range(SPIN_ITERATIONS):
        sol = solve_return(p_rein.p, target[:2], physics, w_out=w_out, **free)
        racket = solve_racket(p_rein.v, p_rein.w, sol.v_out, physics.racket, physics.ball)
        w_new = hit(p_rein.v, p_rein.w, racket, physics.racket, physics.ball)[1]
        if np.max(np.abs(w_new - w_out)) < SPIN_TOL_RADPS:
            return sol, racket
        w_out = w_new
    raise PlanningRefusal("no_solution", "the outgoing spin and the racket did not settle")


def play_one_ball(incoming: BallState, target: np.ndarray, cfg: Config) -> OneBall:
    """Fly `incoming` to the hitting plane, return it towards `target`, fly the return."""
    physics = cfg.physics
    p_rein = plane_crossing(incoming, physics, cfg.hitting.plane_y_m, cfg.hitting.bounces_allowed)
    if p_rein is None:
        return OneBall(p_rein=None, target=target, refusal="does not reach the hitting plane")
    try:
        sol, racket = plan_racket(p_rein, target, cfg)
    except PlanningRefusal as refusal:
        return OneBall(p_rein=p_rein, target=target, refusal=str(refusal))
    v_out, w_out = hit(p_rein.v, p_rein.w, racket, physics.racket, physics.ball)
    flight = landing(BallState(p_rein.t, p_rein.p, v_out, w_out), physics)
    return OneBall(p_rein, target, sol, racket, flight.state, flight.end)
