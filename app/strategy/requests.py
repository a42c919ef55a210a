"""The strategy engine's answer to a plan request: P_rein from the prediction, the plan as a reply."""

from __future__ import annotations

from dataclasses import replace

from ttbot.bus.messages import PlanReply, PlanRequest
from ttbot.physics.model import BallState
from ttbot.strategy.carried import CarriedPlans
from ttbot.strategy.mode import ModeConfig
from ttbot.strategy.planner import Plan, Planner, Refusal, as_planned


def _vec(a) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


def answer(
    planner: Planner, req: PlanRequest, mode: ModeConfig, use_spin: bool
) -> tuple[PlanReply, BallState, Plan | None]:
    """The reply to `req` (the request's mode name over `mode`), the P_rein it planned for, and the plan."""
    pred = req.prediction
    p_rein = as_planned(BallState.of(pred.t_hit, pred.p_hit, pred.v_in, pred.w_in), use_spin)
    if req.mode in ("cooperative", "competitive"):
        mode = replace(mode, name=req.mode)
    plan = planner.plan(p_rein, mode, ball_id=pred.ball_id)
    env = {"request_id": req.request_id, "t_capture": req.t_capture}
    if isinstance(plan, Refusal):
        return PlanReply(ok=False, reason=f"{plan.reason}: {plan.detail}", **env), p_rein, None
    reply = PlanReply(
        ok=True,
        cid=float(min(max(plan.cid, 0.0), 1.0)),
        p_target=(float(plan.target_xy[0]), float(plan.target_xy[1]), 0.0),
        v_out=_vec(plan.v_out),
        dv_out=_vec(plan.dv_out),
        racket_normal=_vec(plan.racket.normal),
        racket_velocity=_vec(plan.racket.velocity),
        t_hit=p_rein.t,
        p_hit=_vec(p_rein.p),
        **env,
    )
    return reply, p_rein, plan


class ReturnLog:
    """The last few planned returns, so a landing event finds the return it belongs to: the plan
    the fsm's stroke carried (arm.command's plan_id, unless the arm refused that stroke:
    fsm.state's refused_plan_id), not merely the newest one. A refined plan whose stroke was not
    feasible leaves the first plan's stroke in force; learning the landing against the refined
    plan would teach the memory an error the model never made."""

    def __init__(self, max_flight_s: float, keep: int = 8) -> None:
        self.max_flight_s = max_flight_s  # a landing later than this after the hit is not that return's [s]
        self.keep = keep
        self.planned: list[tuple[int, BallState, Plan]] = []  # (request_id, P_rein, plan), newest last
        self.executed = CarriedPlans(2 * keep)

    def add(self, request_id: int, p_rein: BallState, plan: Plan) -> None:
        self.planned = [*self.planned[1 - self.keep :], (request_id, p_rein, plan)]
        self.executed.discard(request_id)  # answered: no stroke carries it yet

    def carried(self, plan_id: int) -> None:
        """A stroke carrying plan plan_id was commanded."""
        self.executed.carried(plan_id)

    def refused(self, plan_id: int) -> None:
        """The arm refused the stroke of plan plan_id (the fsm's fsm.state says so): it carries none."""
        self.executed.discard(plan_id)

    def match(self, t_landing: float) -> tuple[BallState, Plan] | None:
        """The newest carried plan for a hit before t_landing [s] (the refined one of a ball planned
        twice, if its stroke was sent); it and every older plan are then forgotten: one landing
        per return."""
        found = [
            (p, plan)
            for rid, p, plan in self.planned
            if rid in self.executed and 0.0 < t_landing - p.t < self.max_flight_s
        ]
        if not found:
            return None
        p_rein, plan = found[-1]
        self.planned = [e for e in self.planned if e[1].t > p_rein.t]
        return p_rein, plan
