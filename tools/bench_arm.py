"""Benchmark cases of the arm: inverse kinematics, an intent's planning, the servo's correction and
cycle, and the servo cycle's timing while the motion thread plans beside it."""

from __future__ import annotations

import atexit
import itertools
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from ttbot.arm.kinematics import ArmModel
from ttbot.arm.motion import StartState, stroke_for
from ttbot.bus.messages import ArmCommand, BallPrediction
from ttbot.config import config_dir
from ttbot.errors import PlanningRefusal
from ttbot.settings import Config
from ttbot.tools.bench_case import Case

BALL = np.array([0.45, -1.2, 0.35])  # a ball the arm meets comfortably [m]
NORMAL = np.array([0.0, 0.95, 0.3]) / np.linalg.norm([0.0, 0.95, 0.3])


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


def _intent(ball: np.ndarray, n: np.ndarray, t_hit: float, intent_id: int = 1) -> ArmCommand:
    return ArmCommand(
        kind="strike", cause="plan", intent_id=intent_id, t_hit=t_hit, ball_id=1, plan_id=1, p_hit=tuple(ball),
        racket_normal=tuple(n), racket_velocity=tuple(1.5 * n),
    )  # fmt: skip


def _plan(cfg: Config) -> Callable[[], object]:
    """One strike intent to the stroke the servo plays (IK, the quintics, the limits, the correction's
    gain): what the motion thread does for each arm.command, from rest."""
    arm, targets = _targets(cfg)
    cycle = itertools.cycle(targets)
    period, zero = 1.0 / cfg.can.servo_rate_hz, np.zeros(7)
    start = StartState(0.0, arm.q_wait, zero, zero, in_progress=False)

    def one() -> object:
        c, n = next(cycle)
        try:
            return stroke_for(arm, cfg.motion, cfg.servo_correction, period, 0.02, _intent(c, n, 0.4), start)
        except PlanningRefusal as refusal:  # a refusal is an answer too: its time counts
            return refusal

    return one


def _servo_correction(cfg: Config) -> Callable[[], object]:
    """One newer prediction moving the strike in force (the arm service's share of the fastest path)."""
    arm, targets = _targets(cfg)
    ball, n = targets[0]
    period, zero = 1.0 / cfg.can.servo_rate_hz, np.zeros(7)
    start = StartState(0.0, arm.q_wait, zero, zero, in_progress=False)
    stroke = stroke_for(arm, cfg.motion, cfg.servo_correction, period, 0.02, _intent(ball, n, 0.4), start)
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
    from ttbot.arm.servo_link import ServoLink

    arm = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())
    link = ServoLink(replace(cfg.can, channel=channel, interface="virtual", simulated=True), arm, config_dir())
    link.open()
    return link, link.bring_up()


def _servo_cycle(cfg: Config) -> Callable[[], object]:
    """One servo cycle: the limiter, the seven RPDOs and the SYNC, and the fault monitor."""
    link, q = _link(cfg, "ttbot-bench-cycle")
    atexit.register(link.close)

    def one() -> object:
        now = time.time()
        out = link.cycle(q, now)
        link.check(now)
        return out

    return one


def _servo_figures(cfg: Config, seconds: float = 2.0) -> dict:
    """Sustained servo rate: one setpoint per SYNC for `seconds`, TPDO arrival jitter."""
    link, q = _link(cfg, "ttbot-bench-sustained")
    arrivals: list[float] = []
    try:
        deadline = time.perf_counter() + seconds
        while time.perf_counter() < deadline:
            seen = link.stamp[0]
            link.cycle(q, time.time())
            wait = time.perf_counter() + 0.1
            while link.stamp[0] == seen and time.perf_counter() < wait:
                time.sleep(0.0002)
            arrivals.append(time.perf_counter())
        fault = link.check(time.time())
    finally:
        link.close()
    gaps = np.diff(arrivals)
    jitter = np.abs(gaps - np.median(gaps))
    return {
        "rate_hz": float(1.0 / np.mean(gaps)),
        "jitter_p50_ms": float(np.percentile(jitter, 50) * 1e3),
        "jitter_p99_ms": float(np.percentile(jitter, 99) * 1e3),
        "cycles": len(gaps),
        "fault": fault,
    }


def _fault_reaction(cfg: Config) -> dict:
    """For each kind of fault, with the servo loop of the arm service on simulated drives: SYNCs
    from the fault to QUICK STOP ACTIVE on every drive not in FAULT (the worst drive), and the
    fault's kind."""
    from ttbot.bus.messages import ArmLease
    from ttbot.services.arm import ArmNode

    def run(node: ArmNode, cycles: int, lease: bool = True, until=None) -> None:
        for _ in range(cycles):
            now = time.time()
            if lease:
                node.on_message(ArmLease(t=now, state="striking"), now)
            node.on_tick(now)
            if until is not None and until():
                break
            time.sleep(max(0.0, now + node.tick_period_s - time.time()))

    def stroke(node: ArmNode) -> None:
        now = time.time()
        node.on_message(_intent(BALL, NORMAL, now + 0.4), now)
        node.motion.wait_idle()
        run(node, 5)

    def broken(node: ArmNode) -> None:
        stroke(node)

        def fail(t):
            raise np.linalg.LinAlgError("injected")

        node.current.at = fail

    faults = {
        "emcy": lambda node: node.link.bank.fault(2),
        "drive_fault_statusword": lambda node: node.link.bank.fault(4, emcy=False),
        "lost_heartbeat": lambda node: node.link.bank.silence(5),
        "stale_lease": stroke,
        "late_cycle": lambda node: time.sleep(0.08),
        "servo_logic_error": broken,
    }
    out = {}
    for k, (kind, inject) in enumerate(faults.items()):
        can = replace(cfg.can, channel=f"ttbot-bench-fault-{k}", interface="virtual", simulated=True)
        node = ArmNode(replace(cfg, can=can, safety=replace(cfg.safety, auto_reset=False)))
        node.start(time.time())
        try:
            run(node, 10)
            inject(node)
            run(node, 200, lease=kind != "stale_lease", until=lambda n=node: bool(n.link.fault))
            run(node, 5, lease=kind != "stale_lease")
            link = node.link
            syncs = []
            for d in link.bank.drives:
                if d.state != "FAULT":
                    entered = [s for s, st in d.history if st == "QUICK STOP ACTIVE" and s > link.fault_cycle]
                    syncs.append(entered[0] - link.fault_cycle if entered else -1)
            out[kind] = {"syncs_to_quick_stop": max(syncs), "fault_kind": link.fault_kind, "fault": link.fault}
        finally:
            node.close()
    return out


def _cycles_while_planning(cfg: Config, seconds: float = 3.0) -> dict:
    """The arm service's servo cycles at their rate on simulated drives, first alone, then with a
    strike intent every 60 ms for the motion thread to plan beside them (and correct with a
    prediction): how late each cycle ran after its slot of the timer's grid [ms] and each plan's time."""
    from ttbot.bus.messages import ArmLease
    from ttbot.services.arm import ArmNode

    can = replace(cfg.can, channel="ttbot-bench-planning", interface="virtual", simulated=True)
    node = ArmNode(replace(cfg, can=can))
    node.start(time.time())
    period = node.tick_period_s
    out: dict = {}
    try:
        for label, every in (("alone", 0), ("planning", 15)):
            late: list[float] = []
            start, k, intent = time.time(), 0, 1
            while time.time() - start < seconds:
                slot = start + k * period
                time.sleep(max(0.0, slot - time.time()))
                now = time.time()
                late.append(now - slot)
                node.on_message(ArmLease(t=now, state="striking"), now)
                if every and k % every == 0:
                    shift = 0.05 if intent % 2 else -0.05  # beyond the correction's reach: a new stroke each time
                    node.on_message(_intent(BALL + np.array([0.0, 0.0, shift]), NORMAL, now + 0.35, intent), now)
                    intent += 1
                node.tick_late_s = now - slot
                node.on_tick(now)
                k += 1
            ms = 1e3 * np.array(late)
            out[label] = {
                "cycle_late_p50_ms": float(np.percentile(ms, 50)), "cycle_late_p99_ms": float(np.percentile(ms, 99)),
                "cycle_late_max_ms": float(ms.max()), "cycles": len(ms),
            }  # fmt: skip
        counts = node.counters()
        plans = 1e3 * np.array(node.plan_s)
        out["planning"].update(
            strokes=counts["strokes"], late_strokes=counts["late_strokes"], fault=node.link.fault,
            plan_p50_ms=float(np.median(plans)), plan_p90_ms=float(np.percentile(plans, 90)),
        )  # fmt: skip
    finally:
        node.close()
    return out


CASES = [
    Case("arm.ik", _ik, target_s=2e-3),
    Case("arm.plan", _plan, target_s=2e-3),
    Case("arm.servo_correction", _servo_correction),
    Case("arm.fault_reaction", None, figures=_fault_reaction),
    Case("arm.cycles_while_planning", None, figures=_cycles_while_planning),
    Case("arm.servo_cycle", _servo_cycle, figures=_servo_figures),  # last: its bus keeps running
]
