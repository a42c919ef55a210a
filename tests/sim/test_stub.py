"""The physics stub: racket contact from the arm's state, the rally referee, the opponent."""

from __future__ import annotations

import numpy as np
import pytest

from ttbot.arm.kinematics import ArmModel
from ttbot.arm.strike import face_centre
from ttbot.bus.messages import ArmState, SimEvent
from ttbot.config import config_dir
from ttbot.physics.model import BallState
from ttbot.physics.prediction import plane_crossing
from ttbot.physics.trajectory import Stop, fly
from ttbot.sim.stub import PhysicsStub, return_probability
from ttbot.strategy.planner import Plan, Planner
from ttbot.strategy.region import CID_MIN, LandingRegion

INCOMING = BallState(0.0, np.array([0.3, 1.0, 0.35]), np.array([0.0, -4.5, 1.0]), np.zeros(3))


@pytest.fixture(scope="module")
def arm(cfg):
    return ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())


def stub_for(cfg, arm, serves) -> PhysicsStub:
    return PhysicsStub(
        cfg.sim.rally,
        cfg.sim.opponent,
        cfg.physics,
        arm,
        LandingRegion.of(cfg.strategy.region),
        cfg.frames.landing,
        serves,
        np.random.default_rng(1),
    )


def events(out) -> list[str]:
    return [m.kind for m in out if isinstance(m, SimEvent)]


def play(stub: PhysicsStub, t_end: float, arm_state) -> list[SimEvent]:
    """Step the stub at 200 Hz; arm_state(t, t_serve) is the arm at t (t_serve: the last serve's time)."""
    seen: list[SimEvent] = []
    t_serve = None
    for k in range(1, int(t_end / 0.005)):
        t = k * 0.005
        if t_serve is not None:
            stub.on_arm_state(arm_state(t, t_serve))
        new = [m for m in stub.step(t) if isinstance(m, SimEvent)]
        t_serve = next((e.t for e in new if e.kind == "serve"), t_serve)
        seen += new
    return seen


def test_a_racket_held_where_the_plan_says_returns_the_ball_to_the_target(cfg, arm):
    p_rein = plane_crossing(INCOMING, cfg.physics, cfg.hitting.plane_y_m, 1)
    plan = Planner(cfg.strategy, cfg.physics, cfg.frames.landing).plan(p_rein, cfg.mode)
    assert isinstance(plan, Plan)
    ik = arm.solve(face_centre(p_rein.p, plan.racket.normal, cfg.physics.ball.radius_m), plan.racket.normal)
    assert ik.ok
    dq = arm.joint_velocity(ik.q, plan.racket.velocity)

    def state(t, t_serve):  # the arm swinging through the hit pose at the planned hit time, at the planned velocity
        t_hit = t_serve + p_rein.t
        dt = float(np.clip(t - t_hit, -0.03, 0.03))
        moving = abs(t - t_hit) < 0.03
        return ArmState(t=t, q=tuple(ik.q + dq * dt), dq=tuple(dq * moving), drive_states=("x",) * 7)

    stub = stub_for(cfg, arm, [INCOMING])
    seen = play(stub, cfg.sim.rally.serve_pause_s + 2.0, state)
    kinds = [e.kind for e in seen]
    assert kinds[:3] == ["serve", "incoming", "robot_hit"]
    landed = next(e for e in seen if e.kind == "landed")
    assert landed.on_opponent_half
    assert np.hypot(*(np.array(landed.p[:2]) - plan.target_xy)) < 0.02  # the true model is the nominal one here


def test_a_swing_reported_late_returns_the_ball_as_the_same_swing_reported_on_time(cfg, arm):
    """The racket accelerates through the hit; its states reach the stub 15 ms after they were
    sampled (a busy host). The contact is decided on the racket at the contact time, not on the
    newest state extrapolated: the return lands where it lands with states on time."""
    p_rein = plane_crossing(INCOMING, cfg.physics, cfg.hitting.plane_y_m, 1)
    plan = Planner(cfg.strategy, cfg.physics, cfg.frames.landing).plan(p_rein, cfg.mode)
    ik = arm.solve(face_centre(p_rein.p, plan.racket.normal, cfg.physics.ball.radius_m), plan.racket.normal)
    dq = arm.joint_velocity(ik.q, plan.racket.velocity)
    k = 25.0  # [1/s]: the joint speeds grow by a quarter every 10 ms through the hit

    def swing(t, t_serve):
        dt = float(np.clip(t - (t_serve + p_rein.t), -0.04, 0.04))
        return ArmState(
            t=t, q=tuple(ik.q + dq * (dt + 0.5 * k * dt**2)), dq=tuple(dq * (1.0 + k * dt)), drive_states=("x",) * 7
        )

    def landing(lag_s: float) -> np.ndarray:
        def late(t, t_serve):  # the state sampled lag_s ago, as it arrives now
            return swing(t - lag_s, t_serve) if t - lag_s > t_serve else swing(t_serve, t_serve)

        seen = play(stub_for(cfg, arm, [INCOMING]), cfg.sim.rally.serve_pause_s + 2.0, late)
        assert [e.kind for e in seen][:3] == ["serve", "incoming", "robot_hit"]
        return np.array(next(e for e in seen if e.kind == "landed").p[:2])

    on_time, late = landing(0.0), landing(0.015)
    assert np.linalg.norm(late - on_time) < 0.01


def test_a_racket_reported_only_once_the_ball_is_into_its_face_still_returns_it(cfg, arm):
    """Arm states come at the servo rate: a fresh one may show the ball already past the face plane."""
    p_rein = plane_crossing(INCOMING, cfg.physics, cfg.hitting.plane_y_m, 1)
    plan = Planner(cfg.strategy, cfg.physics, cfg.frames.landing).plan(p_rein, cfg.mode)
    n, r = plan.racket.normal, cfg.physics.ball.radius_m
    centre = face_centre(p_rein.p, n, r)
    ik = arm.solve(centre, n)
    away = ArmState(t=0.0, q=tuple(arm.q_wait), dq=(0.0,) * 7, drive_states=("x",) * 7)

    def depth(t_flight: float) -> float:  # how far the true ball is into the face held at the hit pose [m]
        p = fly(INCOMING, cfg.physics, Stop(bounces_allowed=1, until_t=t_flight)).state.p
        return r - float(n @ (p - centre))

    def state(t, t_serve):  # the hit pose is first reported a frame after the ball is 5 mm into the face
        late = depth(t - 0.005 - t_serve) > 0.005
        return ArmState(t=t, q=tuple(ik.q), dq=(0.0,) * 7, drive_states=("x",) * 7) if late else away

    seen = play(stub_for(cfg, arm, [INCOMING]), cfg.sim.rally.serve_pause_s + 2.0, state)
    assert "robot_hit" in [e.kind for e in seen]


def test_a_robot_that_does_not_move_misses_and_loses_the_point(cfg, arm):
    still = ArmState(t=0.0, q=tuple(arm.q_wait), dq=(0.0,) * 7, drive_states=("x",) * 7)
    stub = stub_for(cfg, arm, [INCOMING])
    seen = play(stub, cfg.sim.rally.serve_pause_s + 2.0, lambda t, _: still)
    assert "robot_miss" in [e.kind for e in seen] and "robot_hit" not in [e.kind for e in seen]
    assert stub.counters["lost"] == 1


def test_the_opponent_returns_comfortable_balls_more_often_than_edge_balls(cfg):
    opp = cfg.sim.opponent
    assert return_probability(CID_MIN, opp) == pytest.approx(opp.return_probability_easy)
    assert return_probability(1.0, opp) == pytest.approx(opp.return_probability_hard)
    assert return_probability(0.7, opp) < return_probability(0.5, opp)


def test_the_stub_ends_after_the_configured_rallies(cfg, arm):
    from dataclasses import replace

    stub = stub_for(replace(cfg, sim=replace(cfg.sim, rally=replace(cfg.sim.rally, rallies=2))), arm, [INCOMING])
    still = ArmState(t=0.0, q=tuple(arm.q_wait), dq=(0.0,) * 7, drive_states=("x",) * 7)
    kinds = [e.kind for e in play(stub, 2 * (cfg.sim.rally.serve_pause_s + 1.5) + 1.0, lambda t, _: still)]
    assert kinds.count("rally_end") == 2 and kinds[-1] == "done"
