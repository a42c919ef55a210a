"""The table as a set-up's calibration: its surface plane, its normal in the bounce, its net;
the saturating lift; the batch sampler the fits use."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ttbot.physics.ballistics import solve_return
from ttbot.physics.flight import Coefficients, lift_factor
from ttbot.physics.model import BallState
from ttbot.physics.table import contact_z, normal
from ttbot.physics.trajectory import Stop, cross_plane_batch, fly, sample_batch


def with_table(cfg, **kw):
    return replace(cfg.physics, table=replace(cfg.physics.table, **kw))


def test_the_ball_touches_a_lowered_and_tilted_surface_one_radius_above_it(cfg):
    physics = with_table(cfg, surface_z_m=-0.024, surface_slope=(0.0, 0.01))
    start = BallState.of(0.0, [0.1, -0.2, 0.3], [0.0, -3.0, 0.0])  # on the robot's half: no net in the way
    flight = fly(start, physics, Stop(bounces_allowed=0))
    assert flight.end == "landed"
    p = flight.state.p
    n = normal(physics.table)
    surface_point = np.array([0.0, 0.0, -0.024])
    assert (p - surface_point) @ n == pytest.approx(cfg.physics.ball.radius_m, abs=1e-9)
    assert p[2] == pytest.approx(contact_z(p[0], p[1], physics.table, physics.ball), abs=1e-9)
    batch = cross_plane_batch(start.p[None], start.v[None], start.w[None], 0.0, physics, Stop(bounces_allowed=0))
    assert batch.ended("landed")[0] and batch.s[0, :3] == pytest.approx(p, abs=1e-9)


def test_a_tilted_table_bounces_about_its_own_normal(cfg):
    flat = fly(BallState.of(0.0, [0.0, 0.5, 0.3], [0.0, 0.0, -1.0]), cfg.physics, Stop(bounces_allowed=1, until_t=0.35))
    tilted_physics = with_table(cfg, surface_slope=(0.0, 0.05))
    start = BallState.of(0.0, [0.0, 0.5, 0.33], [0.0, 0.0, -1.0])
    tilted = fly(start, tilted_physics, Stop(bounces_allowed=1, until_t=0.35))
    assert flat.state.v[1] == pytest.approx(0.0, abs=1e-9)  # straight down, straight up
    assert tilted.state.v[1] < -0.05  # the surface rises with y: the rebound goes towards -y


def test_a_set_up_without_a_net_lets_a_low_ball_through(cfg):
    low = BallState.of(0.0, [0.0, 0.8, 0.08], [0.0, -8.0, 0.3])
    assert fly(low, cfg.physics, Stop(plane_y=-1.2, bounces_allowed=1)).end == "net"
    assert fly(low, with_table(cfg, has_net=False), Stop(plane_y=-1.2, bounces_allowed=1)).end == "plane"


def test_returns_land_on_a_raised_table_where_asked(cfg):
    physics = with_table(cfg, surface_z_m=0.03)
    p_hit = np.array([0.1, -1.2, 0.35])
    sol = solve_return(p_hit, np.array([0.2, 0.8]), physics, flight_time_s=0.6)
    land = fly(BallState.of(0.0, p_hit, sol.v_out), physics, Stop(bounces_allowed=0))
    assert land.end == "landed" and land.state.p[:2] == pytest.approx([0.2, 0.8], abs=1e-4)
    assert land.state.p[2] == pytest.approx(0.03 + physics.ball.radius_m, abs=1e-9)


def test_the_lift_coefficient_saturates_at_high_spin_parameter(cfg):
    """C_L(S) = C_L,max S / (S + S_half): linear Magnus (k_m) at low S, bounded at high S."""
    ball = cfg.physics.ball
    c = Coefficients.of(ball)
    v = 8.0

    def lift_accel(w: float) -> float:  # spin perpendicular to the flight: |w x v| = w v
        return float(lift_factor(w * v, 0.0, 0.0, v * v, c)) * w * v

    low, half = 0.1, ball.lift_saturation_s * v / ball.radius_m
    assert lift_accel(low) == pytest.approx(ball.k_m * low * v, rel=2e-3)
    assert lift_accel(half) == pytest.approx(0.5 * ball.k_m * half * v, rel=1e-9)
    limit = ball.k_m * ball.lift_saturation_s * v * v / ball.radius_m
    assert lift_accel(2000.0) < limit and lift_accel(2000.0) > 0.9 * lift_accel(1000.0)


def test_sample_batch_follows_the_flight_through_its_bounce(cfg):
    rng = np.random.default_rng(0)
    n = 20
    p = [rng.uniform(-0.3, 0.3, n), rng.uniform(1.0, 1.3, n), rng.uniform(0.2, 0.4, n)]
    v = [rng.uniform(-0.5, 0.5, n), rng.uniform(-8, -5, n), rng.uniform(-0.5, 1.0, n)]
    s0 = np.column_stack([*p, *v, *rng.normal(0, 150, (3, n))])
    times = np.cumsum(np.vstack([np.zeros(n), rng.uniform(0.004, 0.009, (60, n))]), axis=0).T
    out = sample_batch(s0, times, with_table(cfg, has_net=False))
    checked = 0
    for i in range(n):
        start = BallState.of(0.0, s0[i, :3], s0[i, 3:6], s0[i, 6:9])
        for j in (20, 59):
            f = fly(start, with_table(cfg, has_net=False), Stop(bounces_allowed=3, until_t=times[i, j]))
            if f.end == "time":
                assert f.state.p == pytest.approx(out[i, j], abs=2e-5)
                checked += 1
    assert checked > 20
