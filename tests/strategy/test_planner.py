"""Return planning: targets per mode, V_out, R_h, and refusals instead of exceptions."""

from __future__ import annotations

import numpy as np
import pytest

from ttbot.physics.model import BallState
from ttbot.settings import load_config
from ttbot.strategy.planner import Plan, Planner, Refusal, nominal_landing

P_REIN = BallState.of(0.5, [0.1, -1.2, 0.25], [0.2, -5.5, 1.0], [0.0, 0.0, 0.0])


def test_a_cooperative_plan_aims_at_p_oo_and_lands_there_in_the_nominal_world(cfg):
    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing)
    plan = planner.plan(P_REIN, cfg.mode)
    assert isinstance(plan, Plan)
    assert plan.cid == pytest.approx(np.exp(-1))
    assert plan.target_yz == pytest.approx(cfg.strategy.region.comfort_yz_m)
    assert plan.solution.flight_time_s == pytest.approx(cfg.mode.flight_time_s)
    assert nominal_landing(P_REIN, plan.racket, cfg.physics) == pytest.approx(plan.target_xy, abs=1e-3)


def test_a_competitive_plan_passes_the_net_with_the_configured_margin():
    cfg = load_config(["config/modes/competitive.toml"])
    plan = Planner(cfg.strategy, cfg.physics, cfg.frames.landing).plan(P_REIN, cfg.mode)
    assert isinstance(plan, Plan)
    assert plan.cid == cfg.strategy.competitive.cid
    assert plan.solution.net_clearance_m == pytest.approx(cfg.mode.net_clearance_m, abs=1e-4)
    assert nominal_landing(P_REIN, plan.racket, cfg.physics) == pytest.approx(plan.target_xy, abs=1e-3)


def test_an_unplayable_ball_is_refused_with_a_reason(cfg):
    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing)
    low = BallState.of(0.5, [0.1, -1.2, 0.005], [0.2, -5.5, -1.0])
    refusal = planner.plan(low, cfg.mode)
    assert isinstance(refusal, Refusal) and refusal.reason == "below_table"
    assert isinstance(planner.plan(P_REIN, cfg.mode, cid=0.1), Refusal)


def test_a_stroke_the_nominal_net_would_stop_still_has_a_residual_to_learn(cfg):
    """A compensated stroke often passes under the tape in the nominal model and over it in the
    world: its record must exist, or the memory only learns the strokes that clear the net."""
    from ttbot.physics.prediction import landing
    from ttbot.physics.racket import RacketCommand, hit

    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing)
    plan = planner.plan(P_REIN, cfg.mode)
    n = plan.racket.normal + np.array([0.0, 0.0, -0.2])  # the face closed: a low return
    n /= np.linalg.norm(n)
    low = RacketCommand(normal=n, velocity=plan.racket.speed * n)
    v_out, w_out = hit(P_REIN.v, P_REIN.w, low, cfg.physics.racket, cfg.physics.ball)
    assert landing(BallState(P_REIN.t, P_REIN.p, v_out, w_out), cfg.physics).end == "net"
    through = landing(BallState(P_REIN.t, P_REIN.p, v_out, w_out), cfg.physics, through_net=True)
    assert through.end == "landed" and through.state.p[1] > 0.0
    low_plan = Plan(**{**plan.__dict__, "racket": low})
    record = planner.record(P_REIN, low_plan, np.array([0.0, 0.5]))
    assert record is not None
    assert record.residual_xy == pytest.approx(np.array([0.0, 0.5]) - through.state.p[:2])


def test_a_refinement_of_a_ball_keeps_its_target_and_finds_the_newer_p_reins_own_correction(cfg):
    """The refined plan starts from the earlier answers but its correction is the estimate at the
    newer query: the one a plan from scratch finds, not the earlier ball's."""
    from tests.strategy.test_learning import learned_world

    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing, learned_world(cfg))
    first = planner.plan(P_REIN, cfg.mode, ball_id=7)
    assert isinstance(first, Plan) and np.linalg.norm(first.dv_out) > 0.05  # a correction learned
    newer = BallState.of(0.51, P_REIN.p + np.array([0.02, 0.0, -0.01]), P_REIN.v + np.array([0.05, 0.1, -0.05]))
    refined = planner.plan(newer, cfg.mode, ball_id=7)
    assert isinstance(refined, Plan) and refined.target_xy == pytest.approx(first.target_xy)
    other = planner.plan(newer, cfg.mode, ball_id=8)  # another ball is planned from scratch
    assert isinstance(other, Plan) and other.target_xy == pytest.approx(first.target_xy)  # cooperative: P_OO
    assert refined.dv_out == pytest.approx(other.dv_out, abs=2e-3)  # the newer ball's own correction
    assert np.linalg.norm(refined.dv_out - first.dv_out) > 1e-3  # which is not the earlier ball's
    assert refined.v_nominal == pytest.approx(other.v_nominal, abs=2e-3)  # and its own nominal solution
    assert np.linalg.norm(refined.v_nominal - first.v_nominal) > 0.02
    later = BallState(newer.t + 5.0, newer.p, newer.v, newer.w)  # id 7 again, from a restarted tracker
    fresh = planner.plan(later, cfg.mode, ball_id=7)
    assert isinstance(fresh, Plan) and fresh.dv_out == pytest.approx(other.dv_out, abs=1e-6)


def test_a_refinement_in_competitive_mode_keeps_the_landing_point_designated_for_the_ball():
    cfg = load_config(["config/modes/competitive.toml"], ["strategy.competitive.index_policy=range"])
    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing)
    first = planner.plan(P_REIN, cfg.mode, ball_id=3)
    again = planner.plan(BallState.of(0.51, P_REIN.p + np.array([0.01, 0.0, 0.0]), P_REIN.v), cfg.mode, ball_id=3)
    fresh = [planner.plan(P_REIN, cfg.mode, ball_id=10 + k) for k in range(4)]
    assert isinstance(first, Plan) and isinstance(again, Plan)
    assert again.target_xy == pytest.approx(first.target_xy)
    assert len({tuple(np.round(p.target_xy, 6)) for p in fresh if isinstance(p, Plan)}) > 1  # each ball draws anew
