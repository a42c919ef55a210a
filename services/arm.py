"""`ttbot service arm`: the servo link at the SYNC rate, playing the strokes it plans from the fsm's intents.

Each cycle it samples the trajectory in force one period after the slot of the loop timer's grid
the cycle stands for (whole periods apart however late the host runs it, app/arm/cycle.py),
sends it through the safety limiter to the drives followed by the SYNC that applies it (the
cycle owns the SYNC, so each drive takes exactly one setpoint per SYNC however the host's timer
jitters), watches them, and publishes arm.state with the measured joints. A cycle first reads
what waited since the last: the drives' answers on the bus and the fsm's and the tracker's
messages, so the process wakes once a cycle (no CAN receive thread, no wake-up per message).

The arm owns the motion. An arm.command is a strike intent (what the strategy decided); the
cycle that reads it takes the setpoints in force motion.lead_s ahead as the start and hands both
to the motion thread (services/motion.py), which plans the stroke (app/arm/motion.py) beside the
cycle; the first cycle after the plan is done takes it over from the setpoints in force without
a jump (what the servo had corrected fades out). An intent no stroke can answer is refused with
its reason (app/arm/command_check.py, then the planner's), counted and named in arm.state
(intent_id, intent_refused), which also says the stroke in force (its kind, hit time with the
corrections, end) and the reach the arm follows itself (reach_m, reach_s: beyond it the fsm
sends a new intent). With `servo_correction.enabled` each newer ball.prediction moves the strike
in force from the next cycle on (app/arm/servo_correction.py), counted by outcome; arm.state
carries the capture time of the latest correction and when it reached the setpoint.

Safety (app/arm/fault.py): the fsm renews a lease (arm.lease) while it is in command; a stroke
in motion whose lease runs out is stopped. Any fault, the arm's own logic failing included,
stops the arm by quick stop while the cycle and its SYNC go on; the fault is in every arm.state
and in the heartbeat's state, and clears by the automatic rule or by `ttbot arm reset` (the
control request "reset"). With `can.simulated` on the "virtual" interface the CiA 402 drives run
in this process; on "ttbot_uds" they are the `drives` service's, behind the bus.
"""

from __future__ import annotations

import functools
import logging
import sys
import time
import traceback
from dataclasses import replace

import numpy as np

from ttbot.arm.command_check import refusal
from ttbot.arm.fault import AutoReset, Lease
from ttbot.arm.kinematics import ArmModel
from ttbot.arm.motion import reach, start_from, stroke_for
from ttbot.arm.servo_correction import CorrectedStroke
from ttbot.arm.servo_link import COMMAND, INTERNAL, ServoLink
from ttbot.bus.messages import ArmCommand, ArmLease, ArmState, BallPrediction, Message
from ttbot.config import config_dir
from ttbot.services.motion import MotionThread, Planned
from ttbot.services.runtime import Node
from ttbot.services.transport import runtime_dir
from ttbot.settings import Config

log = logging.getLogger("ttbot.arm")
# how long a thread may hold the GIL while another waits (Python's default is 5 ms, more than a
# servo period): a drive configured again (SDO, a thread of its own) must not hold up a cycle.
SWITCH_INTERVAL_S = 0.0005


def can_config(cfg: Config):
    """The [can] section with {runtime_dir} in the channel filled in."""
    channel = cfg.can.channel
    if "{runtime_dir}" in channel:
        channel = channel.replace("{runtime_dir}", str(runtime_dir(cfg.bus)))
    return replace(cfg.can, channel=channel)


class ArmNode(Node):
    name = "arm"

    def __init__(self, cfg: Config) -> None:
        self.arm = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())
        self.link = ServoLink(can_config(cfg), self.arm, config_dir(), cfg.clock)  # its times are `now`'s
        self.tick_period_s = 1.0 / cfg.can.servo_rate_hz
        self.correction = cfg.servo_correction
        self.motion_cfg = cfg.motion
        self.reach = reach(cfg.motion, cfg.servo_correction)
        self.lease = Lease(cfg.safety.command_timeout_s)
        self.auto_reset = AutoReset(cfg.safety)
        self.current: CorrectedStroke | None = None
        self.next: CorrectedStroke | None = None  # planned, taken over at its start
        self.prediction: BallPrediction | None = None  # the newest one
        self.hold = self.arm.q_wait  # the setpoint while no stroke is in force
        self.count = {
            "cycles": 0, "commands": 0, "strokes": 0, "late_strokes": 0, "faults": 0, "resets": 0, "corrections": 0,
        }  # fmt: skip
        self.answered = (0, "")  # (intent_id, why refused or "") of the last intent answered
        self.generation = 0  # plans asked for before the last stop are not played
        self.plan_s: list[float] = []  # how long each plan took (the newest few hundred) [s]
        planner_arm = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())  # the thread's own pinocchio data
        radius = cfg.physics.ball.radius_m
        self.motion = MotionThread(
            functools.partial(stroke_for, planner_arm, cfg.motion, cfg.servo_correction, self.tick_period_s, radius)
        )
        self.corrected: float | None = None  # capture time of a correction not yet in a sent setpoint
        self.last_correction = (0.0, 0.0)  # (capture time, when it reached the setpoint) [s]
        self._fault = ""  # the fault already counted
        self.held = ""  # why the fault in force does not clear by itself now (AutoReset.why_not)

    latest_only = frozenset({"ball.prediction", "arm.lease"})
    # read just before each cycle, which is when they take effect (a prediction moves the setpoint of
    # the cycle that reads it, a command takes over at a cycle): the loop wakes for its timer only
    read_at_tick = frozenset({"arm.command", "arm.lease", "ball.prediction"})

    def inputs(self) -> tuple[str, ...]:
        if self.correction.enabled:
            return ("arm.command", "arm.lease", "ball.prediction")
        return ("arm.command", "arm.lease")

    def start(self, now: float) -> list[Message]:
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self.link.open()
        self.hold = self.link.bring_up()
        self.link.read_in_cycle()  # no CAN receive thread from here on: each cycle reads the bus
        log.info("drives enabled", extra={"fields": {"q": [round(float(v), 4) for v in self.hold]}})
        return []

    def on_message(self, msg: Message, now: float) -> list[Message]:
        if isinstance(msg, ArmLease):
            self.lease.renew(now)
        elif isinstance(msg, BallPrediction):
            self.prediction = msg
            if self.correction.enabled and self.current is not None and self.current.strike:
                self._correct(msg, now)
        elif isinstance(msg, ArmCommand):
            self._command(msg, now)
        return []

    def _command(self, msg: ArmCommand, now: float) -> None:
        """An intent: refused at once with its reason, or planned by the motion thread from the
        setpoints in force motion.lead_s from now."""
        self.lease.renew(now)
        if self.link.fault:
            self._refuse(msg.intent_id, "while_stopped", f"the arm is stopped: {self.link.fault}")
            return
        why = refusal(msg, now, self.motion_cfg.lead_s)
        if why:
            self._refuse(msg.intent_id, why, f"{why.replace('_', ' ')}: hit at {msg.t_hit - now:+.3f} s")
            return
        self.count["commands"] += 1
        start = start_from(self.current, self.next, self.hold, now + self.motion_cfg.lead_s)
        self.motion.submit(msg, start, self.generation)

    def _refuse(self, intent_id: int, reason: str, detail: str) -> None:
        key = f"refused_{reason}"
        self.count[key] = self.count.get(key, 0) + 1
        self.answered = (intent_id, detail)

    def _planned(self, done: Planned) -> None:
        """A plan the motion thread finished: the next stroke, or the intent refused with its reason."""
        self.plan_s = [*self.plan_s[-255:], done.took_s]
        if done.tag != self.generation or self.link.fault:  # asked for before a stop, or done during one
            self.count["plans_after_stop"] = self.count.get("plans_after_stop", 0) + 1
            return
        if done.stroke is None:
            self._refuse(done.intent.intent_id, done.reason, done.refused)
            return
        self.count["strokes"] += 1
        self.next = done.stroke

    def on_tick(self, now: float) -> list[Message]:
        """One servo cycle. Whatever fails in the logic, the cycle (and its SYNC) still goes out."""
        self.count["cycles"] += 1
        # the setpoint one period after this cycle's slot of the timer's grid, not after the moment it
        # ran: whole periods apart, as the drives play them (app/arm/cycle.py)
        t_set = now - self.tick_late_s + self.tick_period_s
        q_set = self.hold
        try:
            self.link.receive(now)  # the drives' answers to the last SYNC, before they are used
            for done in self.motion.done():
                self._planned(done)
            q_set = self._setpoint(now, t_set)
        except Exception as err:
            trace = {"trace": traceback.format_exc(limit=4)}
            log.error(f"servo logic failed: {type(err).__name__}: {err}", extra={"fields": trace})
            self.link.stop(f"internal error: {type(err).__name__}: {err}", INTERNAL, now)
        fault = self.link.check(now)
        if fault:
            self._stopped(now)
        self.link.cycle(q_set, now)
        if not self.link.fault and self.corrected is not None:  # this setpoint is the first with the correction
            self.last_correction, self.corrected = (self.corrected, now), None
        return [self._state(now)]

    def _setpoint(self, now: float, t_set: float):
        if self.link.fault:
            return self.hold
        moving = self.next is not None or (self.current is not None and now < self.current.t_end)
        if moving and not self.lease.fresh(now):
            age = self.lease.age(now)
            self.link.stop(f"command stream stale: no lease from the fsm for {1000 * age:.0f} ms", COMMAND, now)
            return self.hold
        if self.next is not None and (self.current is None or t_set >= self.next.traj.t_start):
            self._take_over(now, t_set)
        return self.current.at(t_set) if self.current is not None else self.hold

    def _stopped(self, now: float) -> None:
        """The arm is stopped: forget the strokes (none resumes after a reset); maybe clear it."""
        link = self.link
        if link.fault != self._fault:
            self._fault = link.fault
            self.count["faults"] += 1
        self.current = self.next = None
        self.generation += 1  # what the motion thread still plans from before the stop is not played
        waiting = link.unhealthy_drives(now, self.auto_reset.cfg.standstill_radps)
        if link.fault_kind == COMMAND and not self.lease.fresh(now):
            waiting.append("the fsm's lease")
        self.held = self.auto_reset.why_not(link.fault_kind, link.fault_t, waiting, now)
        if link.mode == "stopped" and not self.held:
            self.auto_reset.record(now)
            log.warning(f"arm reset by the automatic rule ({link.fault_kind}): {link.fault}")
            self._reset(now, by="auto")

    def _reset(self, now: float, by: str) -> None:
        self._fault = self.held = ""
        self.generation += 1  # a plan asked for before the stop is not played after the reset either
        self.hold = self.link.positions()
        self.link.reset(now, log_it=by != "auto")
        self.count["resets"] += 1

    def on_control(self, command: str, args: dict, now: float) -> tuple[dict, list[Message]]:
        """Operator requests: "reset" clears a stopped arm (logged), "status" says how it stands."""
        if command == "reset":
            was = self.link.fault
            if not was:
                return {"ok": True, "detail": "the arm was not stopped"}, []
            log.warning(f"arm reset by the operator: was stopped ({self.link.fault_kind}): {was}")
            self._reset(now, by="operator")
            return {"ok": True, "detail": f"reset; was stopped: {was}"}, []
        if command == "status":
            link = self.link
            return {"ok": True, "fault": link.fault, "kind": link.fault_kind, "mode": link.mode, "held": self.held}, []
        return {"ok": False, "error": f"unknown command {command!r}"}, []

    def health(self) -> str:
        return "fault" if self.link.fault else "running"

    def health_reason(self) -> str:
        """The fault, and the rule that holds it or when it clears."""
        fault = self.link.fault
        return f"{fault}; {self.held}" if fault and self.held else fault

    def on_failure(self, what: str, err: Exception, now: float) -> list[Message]:
        """A handler of ours raised: the arm stops (the cycle itself never raises)."""
        self.link.stop(f"internal error in {what}: {type(err).__name__}: {err}", INTERNAL, now)
        return []

    def _state(self, now: float) -> ArmState:
        link, cur = self.link, self.current
        kind, t_hit, t_end = "", 0.0, 0.0
        if cur is not None and now < cur.t_end:  # the motion in force
            kind, t_end = cur.traj.cmd.kind, cur.t_end
            if cur.strike:
                t_hit = cur.traj.cmd.t_hit + (cur.in_force[1] if cur.in_force is not None else 0.0)
        return ArmState(
            t=link.sampled_at(),
            q=tuple(link.positions().tolist()),
            dq=tuple(link.velocities().tolist()),
            drive_states=tuple(link.states()),
            fault=link.fault,
            command_seq=cur.traj.cmd.seq if cur else 0,
            command_t_capture=cur.traj.cmd.t_capture if cur else 0.0,
            command_applied_t=cur.traj.applied_t if cur else 0.0,
            correction_t_capture=self.last_correction[0],
            correction_applied_t=self.last_correction[1],
            intent_id=self.answered[0],
            intent_refused=self.answered[1][:256],
            stroke=kind,
            stroke_t_hit=t_hit,
            stroke_t_end=t_end,
            reach_m=self.reach[0],
            reach_s=self.reach[1],
            t_capture=link.sampled_at(),  # what it reports is the drives' sample (the command's is command_t_capture)
        )

    def _take_over(self, now: float, t_set: float) -> None:
        """The next stroke becomes the setpoint source, from the setpoints in force without a jump
        (it was planned from them at its start; a plan done late fades what changed since)."""
        stroke = self.next
        if t_set > stroke.traj.t_start + self.tick_period_s:
            self.count["late_strokes"] += 1
        if self.current is not None:
            stroke.carry_over(self.current, t_set)
        if self.correction.enabled and self.prediction is not None and stroke.strike:
            stroke.correct(self.prediction, t_set)  # the newest prediction may be newer than the command's
        self.current, self.next = stroke, None
        stroke.traj.applied_t = now  # this cycle's setpoint is the new command's: the latency's end
        self.answered = (stroke.traj.cmd.intent_id, "")

    def _correct(self, pred: BallPrediction, now: float) -> None:
        why_not = self.current.correct(pred, now)
        key = f"corrections_{why_not}" if why_not else "corrections"
        self.count[key] = self.count.get(key, 0) + 1
        if not why_not:
            self.corrected = pred.t_capture

    def counters(self) -> dict[str, int]:
        out = dict(self.count)
        for kind, n in self.link.limiter.counts.items():
            out[f"limited_{kind}"] = n
        out["can_receive_errors"] = self.link.receive_errors
        out["plans_superseded"] = self.motion.superseded
        out["plan_errors"] = self.motion.failed
        if self.plan_s:
            out["plan_us_p50"] = int(1e6 * float(np.median(self.plan_s)))
            out["plan_us_max"] = int(1e6 * max(self.plan_s))
        return out

    def close(self) -> None:
        self.motion.close()
        self.link.stop("service stopping", INTERNAL)
        self.link.cycle(self.hold, self.link.clock.at(time.time()))  # the quick stop goes out
        self.link.close()
