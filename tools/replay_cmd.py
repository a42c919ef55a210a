"""`ttbot replay SESSION.mcap [--speed X] [--offline]`: a recorded session through the pipeline again.

Live: the recorded ball observations are published on the capture endpoint (the replay stands
in for the capture process, which must not run), re-timed to now and paced by `--speed`, so the
running tracker, state machine and strategy engine see the session again with their new code
or config. `--offline` runs those stages in this process as fast as possible (tracker core,
state machine fed with the recorded arm states, the planner answering at once) and reports
where their decisions differ from the recorded ones: transitions and plans. The recorded arm
answered the recorded fsm's intents, not the replayed one's: each recorded arm state is given
to the fsm as the arm's answer to its newest intent (taken), with the stroke it reported.
Recordings made before arm.command became an intent (its knots) are read as they were.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import zmq

from ttbot.bus.messages import ArmState, BallObservation, BallPrediction, FsmState, Message, PlanReply, PlanRequest
from ttbot.errors import TtbotError
from ttbot.fsm.machine import RobotFsm
from ttbot.record.session import RecordingError, SessionReader
from ttbot.services.transport import Publisher, Security, endpoint
from ttbot.settings import Config
from ttbot.strategy.planner import Planner
from ttbot.strategy.requests import answer
from ttbot.tracking.watch import BallWatch


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("replay", parents=[common], help="run a recorded session through the pipeline again")
    p.add_argument("session", help="an MCAP recording (ttbot sim / the recorder)")
    p.add_argument("--speed", type=float, default=1.0, help="replay speed (live), 2 = twice as fast")
    p.add_argument("--offline", action="store_true", help="run tracker, fsm and planner here; report differences")
    p.add_argument("--json", action="store_true", help="one JSON object on the last line")
    return {"replay": run}


def _read(path: str) -> tuple[list[Message], SessionReader]:
    """The recording's messages (a cut-off one's up to its last complete chunk); RecordingError, one
    line, for a file that is not a recording of this version (missing, empty, not MCAP)."""
    reader = SessionReader(Path(path))
    messages = [r.msg for r in reader]
    return messages, reader


def run(args: argparse.Namespace, cfg: Config) -> int:
    """The replay's result on stdout; a cut-off recording is replayed as far as it reads, then one
    RecordingError line (exit 2): the session's end is missing from what was compared."""
    if args.speed <= 0:
        raise TtbotError("--speed must be > 0")
    messages, reader = _read(args.session)
    result = offline(messages, cfg) if args.offline else live(messages, cfg, args.speed)
    result["truncated_recording"] = reader.truncated
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key}: {value}")
    if reader.truncated:
        raise RecordingError(
            f"{args.session}: cut off after {len(messages)} messages ({reader.detail}), replayed as far as that: "
            f"'ttbot record recover {args.session}' writes a complete copy"
        )
    return 0


def live(messages, cfg: Config, speed: float) -> dict:
    observations = [m for m in messages if isinstance(m, BallObservation)]
    if not observations:
        raise TtbotError("replay: the recording holds no ball observations")
    ctx = zmq.Context()
    security = Security.of(cfg.bus, "capture")  # it stands in for the capture process, with its key pair
    pub = Publisher(ctx, endpoint(cfg.bus.endpoints["capture"], cfg.bus), "replay", cfg.bus.sndhwm, security=security)
    try:
        time.sleep(0.5)  # slow joiners: let the tracker's subscription arrive before the first message
        t0, start = observations[0].t, time.time()
        for obs in observations:
            due = start + (obs.t - t0) / speed
            time.sleep(max(0.0, due - time.time()))
            now = time.time()
            pub.publish(replace(obs, t=start + (obs.t - t0), t_capture=now))
    finally:
        pub.close()
        security.close()
        ctx.term()
    return {"published": len(observations), "dropped": pub.dropped, "seconds": time.time() - start}


def offline(messages, cfg: Config) -> dict:
    """Tracker, state machine and planner in-process on the recorded observations and arm states."""
    watch = BallWatch(cfg.physics, cfg.tracker, cfg.hitting)
    fsm = RobotFsm(cfg.fsm, cfg.mode.name, np.radians(cfg.arm.waiting_deg))
    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing)
    transitions, plans, predictions = [], [], 0
    recorded_transitions = [(m.t, m.state) for m in messages if isinstance(m, FsmState)]
    recorded_plans = [m for m in messages if isinstance(m, PlanReply)]

    def handle(out, now):
        nonlocal predictions
        queue = list(out)
        while queue:
            msg = queue.pop(0)
            if isinstance(msg, FsmState):
                transitions.append((msg.t, msg.state))
            elif isinstance(msg, BallPrediction):
                predictions += 1
                queue += fsm.on_prediction(msg, now)
            elif isinstance(msg, PlanRequest):
                reply = answer(planner, msg, cfg.mode, cfg.strategy.use_spin_estimate)[0]
                plans.append(reply)
                queue += fsm.on_plan(reply, now)

    for msg in messages:
        if isinstance(msg, BallObservation):
            handle(watch.observe(msg), msg.t)
            handle(fsm.tick(msg.t), msg.t)
        elif isinstance(msg, ArmState):
            taken = fsm.pending.intent_id if fsm.pending is not None else msg.intent_id
            handle(fsm.on_arm_state(replace(msg, intent_id=taken, intent_refused=""), msg.t), msg.t)
    return {
        "observations": watch.counters["observations"],
        "predictions": predictions,
        "transitions": len(transitions),
        "recorded_transitions": len(recorded_transitions),
        "transition_differences": _differences(recorded_transitions, transitions),
        "plans": len(plans),
        "recorded_plans": len(recorded_plans),
        "plan_differences": _plan_differences(recorded_plans, plans),
    }


def _differences(recorded: list[tuple[float, str]], replayed: list[tuple[float, str]], tolerance_s: float = 0.05):
    """Transitions of one run that the other does not make within tolerance_s (state and time)."""

    def unmatched(a, b):
        return [(round(t, 3), s) for t, s in a if not any(s == s2 and abs(t - t2) <= tolerance_s for t2, s2 in b)]

    return {"only_recorded": unmatched(recorded, replayed)[:20], "only_replayed": unmatched(replayed, recorded)[:20]}


def _plan_differences(recorded: list[PlanReply], replayed: list[PlanReply], tolerance_s: float = 0.02) -> list[dict]:
    """Plans for the same hit (t_hit within tolerance_s) whose outcome or target differs."""
    out = []
    for rec in recorded:
        twin = next((p for p in replayed if abs(p.t_hit - rec.t_hit) <= tolerance_s), None)
        if twin is None:
            out.append({"t_hit": round(rec.t_hit, 3), "recorded": rec.ok, "replayed": "no plan"})
        elif twin.ok != rec.ok or np.hypot(*(np.array(twin.p_target[:2]) - np.array(rec.p_target[:2]))) > 0.01:
            out.append({"t_hit": round(rec.t_hit, 3), "recorded": rec.p_target[:2], "replayed": twin.p_target[:2]})
    return out[:20]
