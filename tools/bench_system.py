"""Benchmark cases of the whole system: the fsm's share of the frame-to-setpoint path, and from
one short `ttbot sim` at time scale 1: the latency across the processes (capture time of the
frame to the arm setpoint it changed, by cause, the servo corrections' path by stage) and the
CPU of every process; from a short `ttbot soak`: what a kill -9 of the arm and of the fsm costs."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
import tempfile
from collections.abc import Callable

import numpy as np

from ttbot.arm.motion import reach
from ttbot.bus.messages import ArmState, BallPrediction
from ttbot.bus.wire import encode
from ttbot.fsm.machine import RobotFsm
from ttbot.settings import Config
from ttbot.strategy.planner import Planner
from ttbot.strategy.requests import answer
from ttbot.tools.bench_case import Case

SIM_RALLIES = 5


def _correction(cfg: Config) -> Callable[[], object]:
    """One hit-point correction beyond the arm's reach: a newer prediction in, the encoded intent out
    (the fsm decides; the arm plans the stroke: arm.plan)."""
    fsm = RobotFsm(cfg.fsm, cfg.mode.name, np.radians(cfg.arm.waiting_deg))
    t_hit, p_hit, v_in = 10.6, np.array([0.36, cfg.hitting.plane_y_m, 0.34]), np.array([0.3, -4.5, 1.2])

    def pred(t: float, dz: float) -> BallPrediction:
        p = p_hit + np.array([0.0, 0.0, dz])
        return BallPrediction(
            t=t, ball_id=1, t_hit=t_hit, p_hit=tuple(p), v_in=tuple(v_in), w_in=(0.0,) * 3, covariance=(0.0,) * 36
        )  # fmt: skip

    reach_m, reach_s = reach(cfg.motion, cfg.servo_correction)
    arm = ArmState(
        t=10.0, q=tuple(fsm.q_wait), dq=(0.0,) * 7, drive_states=("OPERATION ENABLED",) * 7, reach_m=reach_m,
        reach_s=reach_s,
    )  # fmt: skip
    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing)
    now = t_hit - cfg.fsm.plan_lead_s + 0.001
    fsm.on_arm_state(arm, 10.0)
    fsm.on_prediction(pred(10.0, 0.0), 10.0)
    (request,) = fsm.on_prediction(pred(now, 0.0), now)
    fsm.on_plan(answer(planner, request, cfg.mode, cfg.strategy.use_spin_estimate)[0], now + 0.01)
    assert fsm.state == "striking"
    k = iter(range(10**9))
    step = reach_m + 0.01  # each prediction moves the hit beyond the reach from the last intent

    def one() -> object:
        i = next(k)
        out = fsm.on_prediction(pred(now + 0.02, step * (1 if i % 2 else -1)), now + 0.02)
        return [encode(m) for m in out]

    assert one(), "a move beyond the arm's reach must send a new intent"
    return one


@functools.cache
def _session(rallies: int = SIM_RALLIES) -> dict:
    """One short `ttbot sim` at time scale 1 on this machine, shared by the system cases."""
    with tempfile.TemporaryDirectory() as out:
        argv = [sys.executable, "-m", "ttbot.tools.cli", "sim", "--rallies", str(rallies), "--json", "--out", out]
        run = subprocess.run(argv, capture_output=True, text=True, timeout=900)
        lines = run.stdout.strip().splitlines()
        if run.returncode != 0 or not lines:
            return {"failed": run.stderr.strip().splitlines()[-1:] or lines[-1:]}
        return json.loads(lines[-1])


def _latency_figures(cfg: Config) -> dict:
    """Frame capture to setpoint by path (the processes' own clocks), against the targets:
    servo correction p50 <= 8 ms and p99 <= 15 ms (the 250 Hz SYNC wait included), plan p50 <= 20 ms."""
    summary = _session()
    if "failed" in summary:
        return summary
    return {
        "rallies": SIM_RALLIES,
        "return_rate": summary["return_rate"],
        "latency_ms": summary["latency_ms"],
        "by_cause": summary["latency_ms_by_cause"],
        "servo_correction_stages": summary["servo_correction_stages_ms"],
        "behind_clock": summary["behind_clock"],
    }


def _cpu_figures(cfg: Config) -> dict:
    """Each process's share of one core over the rallies (/proc), the total (target <= 1.2 of the
    2 cores' 2.0) and the robot's own without the stand-ins (target <= 0.6)."""
    summary = _session()
    return summary.get("cpu", summary)


RESTART_KILLS = 4  # kill -9 of each of the arm and the fsm, in turn
RESTART_EVERY_S = 15.0


def _restart_figures(cfg: Config) -> dict:
    """kill -9 of the arm and of the fsm in a running session (`ttbot soak`): seconds from the kill
    to the restarted process answering "running" (target < 1 s) and from then to the robot's next
    hit (target < 2 s), median and p90 over RESTART_KILLS kills of each, and the balls missed."""
    minutes = (2 * RESTART_KILLS + 1) * RESTART_EVERY_S / 60.0
    with tempfile.TemporaryDirectory() as out:
        argv = [
            sys.executable, "-m", "ttbot.tools.cli", "soak", "--minutes", f"{minutes:.3f}", "--fault-every",
            str(RESTART_EVERY_S), "--faults", "kill:arm,kill:fsm", "--disk-mb", "0", "--json", "--out", out,
        ]  # fmt: skip
        run = subprocess.run(argv, capture_output=True, text=True, timeout=900)
    lines = run.stdout.strip().splitlines()
    if not lines:
        return {"failed": run.stderr.strip().splitlines()[-1:]}
    faults = json.loads(lines[-1])["faults"]
    out: dict = {}
    for kind in ("kill:arm", "kill:fsm"):
        rows = [f for f in faults if f["kind"] == kind]
        running = [f["cause_s"] for f in rows if f["cause_s"] is not None]
        hit = [f["to_next_hit_s"] for f in rows if f["to_next_hit_s"] is not None]
        out[kind] = {
            "kills": len(rows),
            "to_running_s": _median_p90(running),
            "to_next_hit_s": _median_p90(hit),
            "missed": sum(f["missed"] for f in rows),
            "no_hit_after": len(rows) - len(hit),
        }
    return out


def _median_p90(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    return {"median": round(float(np.median(values)), 3), "p90": round(float(np.percentile(values, 90)), 3)}


CASES = [
    Case("system.fsm_correction", _correction),
    Case("system.latency", None, figures=_latency_figures),
    Case("system.cpu", None, figures=_cpu_figures),
    Case("system.restart", None, figures=_restart_figures),
]
