"""Plan requests answered as replies, and landings matched to the return they belong to."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ttbot.bus.messages import BallPrediction, PlanRequest
from ttbot.physics.model import BallState
from ttbot.strategy.planner import Planner
from ttbot.strategy.requests import ReturnLog, answer

PRED = BallPrediction(
    t=1.0,
    ball_id=1,
    t_hit=1.3,
    p_hit=(0.36, -1.2, 0.34),
    v_in=(0.3, -4.5, 1.2),
    w_in=(0.0, 0.0, 0.0),
    covariance=(0.0,) * 36,
    t_capture=1.0,
)


def test_a_request_gets_a_reply_to_the_designated_point_and_keeps_its_envelope(cfg):
    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing)
    reply, p_rein, plan = answer(
        planner, PlanRequest(request_id=4, prediction=PRED, mode="cooperative"), cfg.mode, False
    )
    assert reply.ok and reply.request_id == 4 and plan is not None
    assert np.allclose(reply.p_target[:2], plan.target_xy) and reply.t_hit == p_rein.t == 1.3


def test_an_unreachable_target_is_a_refusal_with_its_reason(cfg):
    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing)
    req = PlanRequest(request_id=5, prediction=PRED, mode="cooperative")
    reply, _, plan = answer(planner, req, replace(cfg.mode, flight_time_s=0.11), False)  # too fast to clear the net
    assert not reply.ok and reply.reason and plan is None


def test_a_landing_matches_the_newest_plan_before_it_once(cfg):
    log = ReturnLog(max_flight_s=2.0)
    first, refined = (BallState(t, np.zeros(3), np.zeros(3), np.zeros(3)) for t in (1.30, 1.31))
    log.add(1, first, "plan a")
    log.add(2, refined, "plan b")
    log.carried(1)
    log.carried(2)
    assert log.match(2.0) == (refined, "plan b")
    assert log.match(2.1) is None  # both plans of that ball are used up
    assert log.match(5.0) is None


def test_a_landing_matches_the_plan_whose_stroke_was_sent_not_a_refined_one_that_was_not():
    """The refined plan's stroke was not feasible: the first plan's stroke played the ball, so the
    landing is that plan's (learned against the refined one, the memory would learn an error the
    model never made)."""
    log = ReturnLog(max_flight_s=2.0)
    first, refined = (BallState(t, np.zeros(3), np.zeros(3), np.zeros(3)) for t in (1.30, 1.31))
    log.add(7, first, "plan a")
    log.add(8, refined, "plan b")
    log.carried(7)
    assert log.match(2.0) == (first, "plan a")
    assert log.match(2.1) is None


def test_a_landing_of_a_plan_no_stroke_carried_is_not_matched():
    log = ReturnLog(max_flight_s=2.0)
    log.add(3, BallState(1.3, np.zeros(3), np.zeros(3), np.zeros(3)), "plan a")
    log.carried(0)  # a recovery carries no plan
    assert log.match(2.0) is None


def test_a_restarted_fsm_reusing_a_request_id_does_not_inherit_the_old_strokes_carry():
    """The fsm numbers its requests from 1 after a restart: plan 1 of the new fsm, whose refined
    stroke was not feasible, must not count as carried because a stroke before the restart carried
    an id 2."""
    log = ReturnLog(max_flight_s=2.0)
    log.add(2, BallState(1.3, np.zeros(3), np.zeros(3), np.zeros(3)), "old plan")
    log.carried(2)
    assert log.match(2.0)[1] == "old plan"
    first, refined = (BallState(t, np.zeros(3), np.zeros(3), np.zeros(3)) for t in (5.30, 5.31))
    log.add(1, first, "plan a")  # the restarted fsm's first request
    log.carried(1)
    log.add(2, refined, "plan b")  # its refinement, whose stroke was not feasible: never carried
    assert log.match(6.0) == (first, "plan a")
