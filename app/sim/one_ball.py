"""One ball, start to finish, on the nominal physics model: the foundation's end-to-end demo.

A real incoming ball is flown to the hitting plane (P_rein), the strategy engine plans a
return for the configured mode (cooperative: to the opponent's most comfortable point), the
racket impact is applied with the forward model, and the return is flown to its landing
point. The services replace this one function with the running system.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.config.sections import Config
from app.physics.model import BallState
from app.physics.prediction import landing, plane_crossing
from app.physics.racket import hit
from app.strategy.planner import Plan, Planner, Refusal


@dataclass(frozen=True)
class OneBall:
    """What happened to one ball. `refusal` is set (and the rest partly empty) when no return."""

    p_rein: BallState | None
    plan: Plan | None = None
    landed: BallState | None = None
    end: str = ""
    refusal: str = ""

    @property
    def error_m(self) -> float:
        """Distance of the landing point from the target [m] (nan when it did not land)."""
        if self.plan is None or self.landed is None or self.end != "landed":
            return float("nan")
        return float(np.linalg.norm(self.landed.p[:2] - self.plan.target_xy))


def play_one_ball(incoming: BallState, planner: Planner, cfg: Config) -> OneBall:
    """Fly `incoming` to the hitting plane, plan and strike the return, fly it to the table."""
    physics = cfg.physics
    p_rein = plane_crossing(incoming, physics, cfg.hitting.plane_y_m, cfg.hitting.bounces_allowed)
    if p_rein is None:
        return OneBall(p_rein=None, refusal="does not reach the hitting plane")
    plan = planner.plan(p_rein, cfg.mode)
    if isinstance(plan, Refusal):
        return OneBall(p_rein=p_rein, refusal=f"{plan.reason}: {plan.detail}")
    v_out, w_out = hit(p_rein.v, p_rein.w, plan.racket, physics.racket, physics.ball)
    flight = landing(BallState(p_rein.t, p_rein.p, v_out, w_out), physics)
    return OneBall(p_rein, plan, flight.state, flight.end)
