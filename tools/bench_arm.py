"""Benchmark cases of the arm: inverse kinematics, strike planning, the servo's correction and cycle."""

from __future__ import annotations

import atexit
import itertools
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from app.arm.kinematics import ArmModel
from app.arm.knots import Trajectory
from app.arm.servo_correction import CorrectedStroke
from app.arm.strike import face_centre, plan_strike
from app.bus.messages import ArmCommand, BallPrediction
from app.config import Config, config_dir
from app.errors import PlanningRefusal
from tools.bench import Case


def _targets(cfg: Config) -> tuple[ArmModel, list[tuple[np.ndarray, np.ndarray]]]:
    arm = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())
    rng = np.random.default_rng(0)
    out = []
    for _ in range(50):
        c = np.array([rng.uniform(0.3, 0.6), cfg.hitting.plane_y_m, rng.uniform(0.25, 0.45)])
        n = np.array([rng.normal(0, 0.1), 0.95, rng.uniform(0.1, 0.4)])
        if arm.solve(c, n / np.linalg.norm(n)).ok:
            out.append((c, n / np.linalg.norm(n)))
    return arm, out


def _ik(cfg: Config) -> Callable[[], object]:
    arm, targets = _targets(cfg)
    cycle = itertools.cycle(targets)
    return lambda: arm.solve(*next(cycle))


def _plan(cfg: Config) -> Callable[[], object]:
    arm, targets = _targets(cfg)
    cycle = itertools.cycle(targets)

    def one() -> object:
        c, n = next(cycle)
        try:
            return plan_strike(arm, 0.0, arm.q_wait, np.zeros(7), 0.4, c, n, 1.5 * n)
        except PlanningRefusal as refusal:  # a refusal is an answer too: its time counts
            return refusal

    return one


def _servo_correction(cfg: Config) -> Callable[[], object]:
    """One newer prediction moving the strike in force (the arm service's share of the fastest path)."""
    arm, targets = _targets(cfg)
    ball, n = targets[0]
    period = 1.0 / cfg.can.servo_rate_hz
    strike = plan_strike(arm, 0.0, arm.q_wait, np.zeros(7), 0.4, face_centre(ball, n, 0.02), n, 1.5 * n)
    times, q = strike.knots(period)
    cmd = ArmCommand(kind="strike", t_hit=0.4, ball_id=1, p_hit=tuple(ball), times=tuple(times), q=tuple(q.ravel()))
    stroke = CorrectedStroke(Trajectory(cmd), arm, cfg.servo_correction, period)
    k = itertools.count()

    def one() -> object:
        i = next(k)
        p = ball + np.array([0.0, 0.0, 0.01 if i % 2 else -0.01])
        pred = BallPrediction(
            t=0.2, ball_id=1, t_hit=0.4, p_hit=tuple(p), v_in=(0.0, -5.0, 0.0), w_in=(0.0,) * 3, covariance=(0.0,) * 36
        )  # fmt: skip
        why_not = stroke.correct(pred, 0.2)
        assert why_not == "", why_not
        return stroke.at(0.2 + period)

    return one


def _link(cfg: Config, channel: str):
    from app.arm.servo_link import ServoLink

    arm = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())
    link = ServoLink(replace(cfg.can, channel=channel, interface="virtual", simulated=True), arm, config_dir())
    link.open()
    return link, link.bring_up()


def _servo_cycle(cfg: Config) -> Callable[[], object]:
    link, q = _link(cfg, "ttbot-bench-cycle")
    atexit.register(link.close)

    def one() -> object:
        out = link.send(q)
        link.check()
        return out

    return one


def _servo_figures(cfg: Config, seconds: float = 2.0) -> dict:
    """Sustained servo rate: one setpoint per SYNC for `seconds`, TPDO arrival jitter."""
    link, q = _link(cfg, "ttbot-bench-sustained")
    arrivals: list[float] = []
    link.nodes[0].tpdo[1].add_callback(lambda m: arrivals.append(time.perf_counter()))
    try:
        deadline = time.perf_counter() + seconds
        while time.perf_counter() < deadline:
            link.send(q)
            link.nodes[0].tpdo[1].wait_for_reception(timeout=0.1)
        fault = link.check()
    finally:
        link.close()
    gaps = np.diff(arrivals)
    jitter = np.abs(gaps - link.period)
    return {
        "rate_hz": float(1.0 / np.mean(gaps)),
        "jitter_p50_ms": float(np.percentile(jitter, 50) * 1e3),
        "jitter_p99_ms": float(np.percentile(jitter, 99) * 1e3),
        "cycles": len(gaps),
        "fault": fault,
    }


CASES = [
    Case("arm.ik", _ik, target_s=2e-3),
    Case("arm.plan", _plan, target_s=2e-3),
    Case("arm.servo_correction", _servo_correction),
    Case("arm.servo_cycle", _servo_cycle, figures=_servo_figures),  # last: its bus keeps running
]
