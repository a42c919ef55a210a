"""Inverse ballistics: returns land where asked, clear the net as asked, or are refused."""

from __future__ import annotations

import numpy as np
import pytest

from ttbot.errors import PlanningRefusal
from ttbot.physics.ballistics import solve_return
from ttbot.physics.model import BallState
from ttbot.physics.prediction import landing


def land(p_hit, v_out, w_out, physics):
    flight = landing(BallState.of(0.0, p_hit, v_out, w_out), physics)
    assert flight.end == "landed"
    return flight


@pytest.mark.parametrize("flight_time_s", [0.35, 0.6, 0.9])
def test_a_return_for_a_flight_time_lands_on_the_target_at_that_time(cfg, flight_time_s):
    rng = np.random.default_rng(2)
    for _ in range(10):
        p_hit = np.array([rng.uniform(-0.6, 0.6), -1.2, rng.uniform(0.25, 0.45)])
        target = np.array([rng.uniform(-0.6, 0.6), rng.uniform(0.5, 1.2)])
        w_out = rng.normal(0, 80, 3)
        sol = solve_return(p_hit, target, cfg.physics, w_out=w_out, flight_time_s=flight_time_s)
        flight = land(p_hit, sol.v_out, w_out, cfg.physics)
        assert np.linalg.norm(flight.state.p[:2] - target) < 1e-3  # the bound
        assert np.linalg.norm(flight.state.p[:2] - target) < 2e-5  # two RK4 integrations' own error
        assert flight.state.t == pytest.approx(flight_time_s, abs=5e-6)
        assert sol.net_clearance_m > 0


@pytest.mark.parametrize("margin", [0.02, 0.10, 0.30])
def test_a_return_for_a_net_clearance_passes_the_tape_by_that_margin(cfg, margin):
    p_hit = np.array([0.2, -1.2, 0.25])
    target = np.array([-0.3, 0.9])
    sol = solve_return(p_hit, target, cfg.physics, net_clearance_m=margin)
    assert sol.net_clearance_m == pytest.approx(margin, abs=1e-6)
    flight = land(p_hit, sol.v_out, np.zeros(3), cfg.physics)
    assert np.linalg.norm(flight.state.p[:2] - target) < 2e-5


def test_the_landing_jacobian_matches_finite_differences(cfg):
    p_hit, target, w_out = np.array([0.1, -1.2, 0.3]), np.array([0.2, 0.8]), np.array([0.0, 30.0, 60.0])
    sol = solve_return(p_hit, target, cfg.physics, w_out=w_out, flight_time_s=0.5)
    numeric = np.zeros((2, 3))
    for k in range(3):
        dv = np.zeros(3)
        dv[k] = 1e-4
        plus = land(p_hit, sol.v_out + dv, w_out, cfg.physics).state.p[:2]
        minus = land(p_hit, sol.v_out - dv, w_out, cfg.physics).state.p[:2]
        numeric[:, k] = (plus - minus) / 2e-4
    assert sol.jacobian == pytest.approx(numeric, rel=1e-4, abs=1e-6)


def test_a_low_fast_return_that_cannot_clear_the_net_is_refused_with_the_reason(cfg):
    with pytest.raises(PlanningRefusal) as err:
        solve_return(np.array([0.0, -1.2, 0.06]), np.array([0.0, 0.3]), cfg.physics, flight_time_s=0.2)
    assert err.value.reason == "net"
    with pytest.raises(PlanningRefusal) as err:
        solve_return(
            np.array([0.0, -1.2, 0.06]),
            np.array([0.0, 0.3]),
            cfg.physics,
            net_clearance_m=0.5,
            flight_time_range_s=(0.15, 0.4),
        )
    assert err.value.reason == "net"


@pytest.mark.parametrize("target", [(0.0, -0.5), (0.0, 1.6), (0.9, 0.5)])
def test_a_target_off_the_opponents_half_is_refused(cfg, target):
    with pytest.raises(PlanningRefusal) as err:
        solve_return(np.array([0.0, -1.2, 0.3]), np.array(target), cfg.physics, flight_time_s=0.5)
    assert err.value.reason == "target_off_table"


def test_a_hit_point_at_the_table_surface_is_refused(cfg):
    with pytest.raises(PlanningRefusal) as err:
        solve_return(np.array([0.0, -1.2, 0.01]), np.array([0.0, 0.5]), cfg.physics, flight_time_s=0.5)
    assert err.value.reason == "below_table"
