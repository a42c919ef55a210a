"""Flight model: closed form, an independent integrator, events, and the batch path."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ttbot.physics.flight import Coefficients, components, rk4_step, state_of
from ttbot.physics.model import BallState
from ttbot.physics.prediction import landing, plane_crossing
from ttbot.physics.trajectory import END_CODES, Stop, cross_plane_batch, fly
from ttbot.sim.ball_states import load_ball_states


def fly_for(state: BallState, duration_s: float, ball, dt_s: float) -> BallState:
    """Free flight (no table) for exactly duration_s in equal RK4 steps of about dt_s."""
    n = int(np.ceil(duration_s / dt_s - 1e-9))
    s, c = components(state), Coefficients.of(ball)
    for _ in range(n):
        s = rk4_step(s, duration_s / n, c)
    return state_of(state.t + duration_s, s)


def reference_rhs(ball):
    g = np.array([0.0, 0.0, -ball.gravity_mps2])

    def rhs(_t, s):
        v, w = s[3:6], s[6:9]
        spin_parameter = ball.radius_m * np.linalg.norm(np.cross(w, v)) / (v @ v)
        lift = ball.k_m / (1.0 + spin_parameter / ball.lift_saturation_s) * np.cross(w, v)
        a = g - ball.k_d * np.linalg.norm(v) * v + lift
        return np.concatenate([v, a, -ball.spin_decay_per_s * w])

    return rhs


def test_free_fall_matches_the_closed_form(cfg):
    ball = replace(cfg.physics.ball, k_d=0.0, k_m=0.0)
    s0 = BallState.of(0.0, [0.1, 0.5, 0.4], [0.3, -4.0, 2.0], [0.0, 100.0, 0.0])
    out = fly_for(s0, 0.8, ball, cfg.physics.integration.dt_s)
    g = np.array([0.0, 0.0, -ball.gravity_mps2])
    assert out.p == pytest.approx(s0.p + s0.v * 0.8 + 0.5 * g * 0.8**2, abs=1e-12)
    assert out.v == pytest.approx(s0.v + g * 0.8, abs=1e-12)


@pytest.mark.parametrize("w", [[0.0, 0.0, 0.0], [20.0, -150.0, 40.0], [-200.0, 0.0, 60.0]])
def test_drag_and_magnus_flight_matches_solve_ivp_after_one_second(cfg, w):
    ball = cfg.physics.ball
    s0 = BallState.of(0.0, [0.0, 1.5, 0.3], [0.5, -6.0, 1.5], w)
    ref = solve_ivp(
        reference_rhs(ball),
        (0.0, 1.0),
        np.concatenate([s0.p, s0.v, s0.w]),
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
    ).y[:, -1]
    out = fly_for(s0, 1.0, ball, cfg.physics.integration.dt_s)
    assert np.abs(out.p - ref[:3]).max() < 1e-3  # the bound
    assert np.abs(out.p - ref[:3]).max() < 5e-6  # what RK4 at the configured step gives (physics.integration)
    assert np.abs(out.v - ref[3:6]).max() < 5e-6
    assert np.abs(out.w - ref[6:9]).max() < 1e-9


def test_spin_changes_the_flight_by_tens_of_centimetres(cfg):
    plain = BallState.of(0.0, [0.0, 1.3, 0.3], [0.0, -7.0, 1.0], [0.0, 0.0, 0.0])
    topspin = replace(plain, w=np.array([150.0, 0.0, 0.0]))  # w_x > 0: forward roll towards -y
    a, b = landing(plain, cfg.physics), landing(topspin, cfg.physics)
    assert a.end == b.end == "landed"
    assert abs(a.state.p[1] - b.state.p[1]) > 0.1  # topspin dives: lands much shorter


def test_plane_crossing_time_and_point_match_solve_ivp_events(cfg):
    physics = cfg.physics
    s0 = BallState.of(0.0, [0.1, 1.2, 0.35], [0.2, -7.5, 0.3], [30.0, 50.0, -20.0])
    crossing = fly(s0, physics, Stop(plane_y=0.5, bounces_allowed=0))
    assert crossing.end == "plane"

    def at_plane(_t, s):
        return s[1] - 0.5

    at_plane.terminal = True
    ref = solve_ivp(
        reference_rhs(physics.ball),
        (0.0, 2.0),
        np.concatenate([s0.p, s0.v, s0.w]),
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        events=at_plane,
    )
    assert crossing.state.t == pytest.approx(ref.t_events[0][0], abs=1e-7)  # RK4 at the configured 50 ms step
    assert crossing.state.p == pytest.approx(ref.y_events[0][0][:3], abs=1e-6)


def test_incoming_ball_bounces_once_then_crosses_the_hitting_plane(cfg):
    s0 = BallState.of(0.0, [0.0, 1.4, 0.3], [0.0, -6.0, 1.2], [0.0, 0.0, 0.0])
    flight = fly(s0, cfg.physics, Stop(plane_y=-1.2, bounces_allowed=1))
    assert flight.end == "plane" and len(flight.bounces) == 1
    bounce = flight.bounces[0]
    assert bounce.p[2] == pytest.approx(cfg.physics.ball.radius_m, abs=1e-8)
    assert -1.37 < bounce.p[1] < 0.0
    assert flight.state.p[1] == pytest.approx(-1.2, abs=1e-7)
    assert plane_crossing(s0, cfg.physics, -1.2, bounces_allowed=0) is None  # the bounce ends it


def test_a_low_ball_hits_the_net_and_a_wide_ball_leaves_the_table(cfg):
    into_net = BallState.of(0.0, [0.0, 1.0, 0.12], [0.0, -8.0, 0.0])
    assert fly(into_net, cfg.physics, Stop(plane_y=-1.2, bounces_allowed=1)).end == "net"
    wide = BallState.of(0.0, [0.0, 1.0, 0.3], [3.0, -3.0, 0.5])
    out = fly(wide, cfg.physics, Stop(plane_y=-1.2, bounces_allowed=1))
    assert out.end == "off_table" and abs(out.state.p[0]) > cfg.physics.table.width_m / 2


def test_batch_prediction_agrees_with_one_ball_at_a_time(cfg, shared_data):
    balls = load_ball_states(shared_data / "deepmind-ball-states" / "rallies.json").towards_robot()
    pick = np.random.default_rng(1).choice(len(balls), 300, replace=False)
    stop = Stop(plane_y=-1.2, bounces_allowed=1)
    batch = cross_plane_batch(balls.p[pick], balls.v[pick], balls.w[pick], 0.0, cfg.physics, stop)
    for row, i in enumerate(pick):
        one = fly(balls.state(int(i)), cfg.physics, stop)
        assert END_CODES[batch.end[row]] == one.end
        assert batch.t[row] == pytest.approx(one.state.t, abs=1e-12)
        assert batch.s[row, :3] == pytest.approx(one.state.p, abs=1e-12)
        assert batch.bounces[row] == len(one.bounces)
    assert batch.ended("plane").mean() > 0.8  # most real incoming balls reach the hitting plane


def test_a_state_a_little_below_the_surface_bounces_instead_of_flying_through_the_table(cfg):
    # a tracker's estimate at the moment of contact can sit a few millimetres inside the table
    inside = BallState.of(0.0, [0.0, -0.9, 0.005], [0.0, -4.0, -3.0])
    flight = fly(inside, cfg.physics, Stop(plane_y=-1.2, bounces_allowed=1))
    assert flight.end == "plane" and len(flight.bounces) == 1
    assert flight.state.p[2] > 0.05 and flight.state.v[2] > 0


def test_the_batch_also_bounces_states_that_start_in_contact(cfg):
    states = [
        BallState.of(0.0, [0.0, -0.9, 0.005], [0.0, -4.0, -3.0]),
        BallState.of(0.0, [0.1, 1.0, 0.3], [0.0, -6.0, 1.2]),
    ]
    stop = Stop(plane_y=-1.2, bounces_allowed=1)
    batch = cross_plane_batch(
        np.array([s.p for s in states]),
        np.array([s.v for s in states]),
        np.array([s.w for s in states]),
        0.0,
        cfg.physics,
        stop,
    )
    for row, state in enumerate(states):
        one = fly(state, cfg.physics, stop)
        assert END_CODES[batch.end[row]] == one.end
        assert batch.s[row, :3] == pytest.approx(one.state.p, abs=1e-9)
        assert batch.bounces[row] == len(one.bounces)
