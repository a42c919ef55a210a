"""The tracker service's core: new balls get new ids, incoming ones predictions, returns a landing."""

from __future__ import annotations

import numpy as np

from ttbot.bus.messages import BallLanding, BallObservation, BallPrediction
from ttbot.physics.model import BallState
from ttbot.physics.trajectory import Stop, fly
from ttbot.tracking.watch import BallWatch


def observations(start: BallState, physics, t_end: float, rate_hz: float = 200.0, sigma: float = 0.002, seed=0):
    rng = np.random.default_rng(seed)
    state, t, out = start, start.t, []
    while t < t_end:
        t += 1.0 / rate_hz
        flight = fly(state, physics, Stop(bounces_allowed=3, until_t=t))
        if flight.end != "time":
            break
        state = flight.state
        p = state.p + rng.normal(0.0, sigma, 3)
        out.append(BallObservation(t=t, p=tuple(p), cameras=("ca", "cb"), residual_px=0.3, t_capture=t))
    return out


def test_an_incoming_ball_gets_predictions_and_a_return_gets_its_landing(cfg):
    watch = BallWatch(cfg.physics, cfg.tracker, cfg.hitting)
    incoming = BallState(0.0, np.array([0.2, 1.2, 0.3]), np.array([0.0, -5.0, 1.2]), np.zeros(3))
    out = [m for obs in observations(incoming, cfg.physics, 0.45) for m in watch.observe(obs)]
    preds = [m for m in out if isinstance(m, BallPrediction)]
    assert preds and all(p.ball_id == 1 for p in preds)
    assert abs(preds[-1].p_hit[1] - cfg.hitting.plane_y_m) < 1e-6
    ret = BallState(0.5, np.array([0.3, -1.2, 0.35]), np.array([-0.4, 4.0, 1.6]), np.zeros(3))
    truth = fly(ret, cfg.physics, Stop(bounces_allowed=0))
    out = [m for obs in observations(ret, cfg.physics, 1.6, seed=1) for m in watch.observe(obs)]
    (landing,) = [m for m in out if isinstance(m, BallLanding)]
    assert landing.ball_id == 2 and watch.counters["tracks"] == 2
    assert np.linalg.norm(np.array(landing.p[:2]) - truth.state.p[:2]) < 0.02
    assert abs(landing.t - truth.state.t) < 0.01
