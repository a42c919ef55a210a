"""Return planning: targets per mode, V_out, R_h, and refusals instead of exceptions."""

from __future__ import annotations

import numpy as np
import pytest

from app.config import load_config
from app.physics.model import BallState
from app.strategy.planner import Plan, Planner, Refusal, nominal_landing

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
    from app.physics.prediction import landing
    from app.physics.racket import RacketCommand, hit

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
