"""Table bounce (Nakashima et al. 2010 rigid model): restitution, friction, spin coupling."""

from __future__ import annotations

import numpy as np
import pytest

from ttbot.physics.contact import ROLLING_ALPHA, impact
from ttbot.physics.table import bounce

UP = np.array([0.0, 0.0, 1.0])


def test_a_vertical_drop_without_spin_rebounds_with_the_restitution(cfg):
    v, w = bounce(np.array([0.0, 0.0, -3.0]), np.zeros(3), cfg.physics.table, cfg.physics.ball)
    assert v == pytest.approx([0.0, 0.0, 3.0 * cfg.physics.table.restitution])
    assert w == pytest.approx(np.zeros(3))


def test_sliding_friction_follows_the_model_formula(cfg):
    table, r = cfg.physics.table, cfg.physics.ball.radius_m
    v_in, w_in = np.array([0.0, -5.0, -2.0]), np.array([10.0, 0.0, 7.0])
    v, w = bounce(v_in, w_in, table, cfg.physics.ball)
    v_t = np.array([0.0, -5.0 + r * 10.0, 0.0])  # contact point slip u_t - r (w x n)
    alpha = table.friction * (1 + table.restitution) * 2.0 / np.linalg.norm(v_t)
    assert alpha < ROLLING_ALPHA  # this case slides throughout the contact
    assert v == pytest.approx([0.0, -5.0 - alpha * v_t[1], 2.0 * table.restitution])
    assert w == pytest.approx(w_in + 1.5 * alpha / r * np.cross(UP, v_t))
    assert w[2] == pytest.approx(7.0)  # spin about the normal is untouched


def test_sliding_loses_the_coulomb_impulse_and_topspin_keeps_or_adds_speed(cfg):
    v_in = np.array([0.0, -5.0, -2.0])

    def along(wx: float) -> float:
        # moving towards -y, topspin has w_x > 0: the bottom of the ball moves backwards (+y)
        return -bounce(v_in, np.array([wx, 0.0, 0.0]), cfg.physics.table, cfg.physics.ball)[0][1]

    coulomb = cfg.physics.table.friction * (1 + cfg.physics.table.restitution) * 2.0
    assert along(-150.0) == pytest.approx(along(0.0)) == pytest.approx(5.0 - coulomb)  # both slide throughout
    assert along(0.0) < along(150.0) < 5.0  # slip 2 m/s: reaches rolling, loses less
    assert along(400.0) > 5.0  # r w = 8 m/s: the contact point slides backwards, friction pushes on


def test_with_enough_friction_the_ball_leaves_rolling(cfg):
    r = 0.02
    v, w = impact(np.array([0.0, -1.0, -3.0]), np.zeros(3), UP, np.zeros(3), 0.9, 5.0, r)
    contact_slip = v - r * np.cross(w, UP)
    assert contact_slip[:2] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert v[1] == pytest.approx(-1.0 * (1 - ROLLING_ALPHA))


def test_a_bounce_never_adds_energy(cfg):
    rng = np.random.default_rng(3)
    m, r = cfg.physics.ball.mass_kg, cfg.physics.ball.radius_m
    inertia = 2.0 / 3.0 * m * r * r

    def energy(v, w):
        return 0.5 * m * v @ v + 0.5 * inertia * w @ w

    for _ in range(200):
        v_in = rng.normal(0, 4, 3)
        v_in[2] = -abs(v_in[2]) - 0.1
        w_in = rng.normal(0, 150, 3)
        v, w = bounce(v_in, w_in, cfg.physics.table, cfg.physics.ball)
        assert energy(v, w) <= energy(v_in, w_in) + 1e-12


def test_a_ball_moving_away_from_the_plane_is_not_touched():
    v, w = impact(np.array([0.0, 1.0, 2.0]), np.ones(3), UP, np.zeros(3), 0.9, 0.3, 0.02)
    assert v == pytest.approx([0.0, 1.0, 2.0]) and w == pytest.approx(np.ones(3))


def test_impact_is_vectorised_over_balls(cfg):
    v = np.array([[0.0, -5.0, -2.0], [1.0, 2.0, -1.0]])
    w = np.array([[10.0, 0.0, 7.0], [0.0, 100.0, 0.0]])
    both = bounce(v, w, cfg.physics.table, cfg.physics.ball)
    for i in range(2):
        one = bounce(v[i], w[i], cfg.physics.table, cfg.physics.ball)
        assert both[0][i] == pytest.approx(one[0]) and both[1][i] == pytest.approx(one[1])


def test_one_ball_and_a_batch_of_balls_follow_the_same_equations():
    """The single-ball path (plain floats, for the planner) against the array path, racket-like
    planes at any angle and speed, sliding and rolling, approaching or not."""
    rng = np.random.default_rng(4)
    n = rng.normal(size=(500, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    v, w, v_plane = rng.normal(0, 5, (500, 3)), rng.normal(0, 150, (500, 3)), rng.normal(0, 2, (500, 3))
    e = rng.uniform(0.6, 0.95, 500)
    batch = impact(v, w, n, v_plane, e, 0.25, 0.02)
    for i in range(500):
        one = impact(v[i], w[i], n[i], v_plane[i], e[i], 0.25, 0.02)
        assert one[0] == pytest.approx(batch[0][i], abs=1e-12) and one[1] == pytest.approx(batch[1][i], abs=1e-9)
