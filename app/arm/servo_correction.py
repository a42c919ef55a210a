"""The servo's own correction of the stroke in force, from each newer hitting-plane prediction.

A new stroke costs a new intent from the fsm and a plan that starts motion.lead_s ahead; this
moves the stroke in force from the next servo cycle on instead: the shortest path from a camera
frame to the setpoint. For a stroke planned to meet the ball at p_plan at t_plan (pose q_hit):
    dp = p_pred - p_plan                            (both on the hitting plane)
    dq = T' (T T' + lambda^2 I)^-1 [dp; 0]          T = [J_p; B J_w]: the racket centre moves by dp,
                                                    its face normal does not turn (B: the two axes
                                                    across the normal, as in the IK)
    dt = t_pred - t_plan
    setpoint(t) = q_cmd(t - tau(t)) + o(t)
where (o, tau) runs on a quintic from its value, rate and acceleration now to (dq, dt) at rest
at the new hit time (the racket's velocity at the hit is the planned one), then back to zero
at rest at the command's end (the recovery ends in the waiting posture as planned). A newer
prediction starts a new quintic from where the last one is, so the setpoint stays smooth.
Larger moves than max_move_m are left to a new intent from the fsm (the arm publishes this
reach: app/arm/motion.py `reach`); a correction that would ask
more of the joints than limit_share of their limits (or the stroke's own peak, if higher)
is refused and the stroke in force stays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ttbot.arm.kinematics import ArmModel, perpendicular_basis
from ttbot.arm.strike import Quintic
from ttbot.arm.stroke_path import PlannedStroke
from ttbot.bus.messages import BallPrediction
from ttbot.schema import param

WIDTH = 8  # o (7 joints [rad]) and tau [s] in one quintic
KEPT = 3  # blends kept: the newest and the two before it (the setpoints just before it)


@dataclass(frozen=True)
class ServoCorrectionConfig:
    """The servo's correction of the stroke in force from each newer prediction."""

    enabled: bool = True  # the shortest path from a frame to the setpoint (no new stroke, no command lead)
    max_move_m: float = param(0.05, ge=0.0, le=0.2)  # larger hit-point moves wait for the fsm's new stroke [m]
    max_shift_s: float = param(0.02, ge=0.0, le=0.1)  # larger hit-time changes likewise [s]
    min_lead_s: float = param(0.03, gt=0.0, le=0.5)  # no correction closer to the hit than this [s]
    limit_share: float = param(0.95, gt=0.0, le=1.0)  # share of the joints' speed and acceleration limits it may use
    damping: float = param(0.02, gt=0.0)  # damped least squares lambda
    deadband_m: float = param(
        0.001, ge=0.0, le=0.01
    )  # a hit point within this of the one in force: no new correction [m]
    deadband_s: float = param(0.0005, ge=0.0, le=0.005)  # ... and a hit time within this of it [s]


class CorrectedStroke:
    """The setpoints of one planned stroke with the servo's corrections on top of it."""

    def __init__(self, traj: PlannedStroke, arm: ArmModel, cfg: ServoCorrectionConfig, period_s: float) -> None:
        self.traj = traj
        self.arm = arm
        self.cfg = cfg
        self.period_s = period_s
        self.t_end = float(traj.t_end)
        # (to the hit, back to zero) quintics, each in force from its rise's start to the next one's
        self.blends: list[tuple[Quintic, Quintic]] = []
        self.in_force: tuple[np.ndarray, float] | None = None  # (dp [m], dt [s]) of the newest correction
        cmd = traj.cmd
        self.strike = cmd.kind == "strike" and cmd.ball_id > 0
        if self.strike:
            q_hit = traj.strike.q_hit
            _, normal = arm.racket(q_hit)
            J = arm.jacobian(q_hit)
            task = np.vstack([J[:3], perpendicular_basis(normal) @ J[3:]])
            self.gain = task.T @ np.linalg.inv(task @ task.T + cfg.damping**2 * np.eye(5))  # (7, 5)

    def offsets(self, t: np.ndarray, order: int = 0, blends: list | None = None) -> np.ndarray:
        """(n, 8): o [rad] and tau [s] (or their derivatives) at times t (n,) [s], from the blends
        in force (or from `blends`)."""
        blends = self.blends if blends is None else blends
        t = np.atleast_1d(np.asarray(t, float))
        out = np.zeros((len(t), WIDTH))
        for k, (rise, fall) in enumerate(blends):
            until = blends[k + 1][0].t0 if k + 1 < len(blends) else np.inf
            first = (t >= rise.t0) & (t <= rise.t1) & (t < until)
            second = (t > rise.t1) & (t <= fall.t1) & (t < until)
            if first.any():
                out[first] = rise.at(t[first], order)
            if second.any():
                out[second] = fall.at(t[second], order)
        return out

    def sample(self, t: np.ndarray, blends: list | None = None) -> np.ndarray:
        """Setpoints (n, 7) [rad] at times t (n,) [s] (with `blends` instead of those in force)."""
        t = np.atleast_1d(np.asarray(t, float))
        off = self.offsets(t, blends=blends)
        return self.traj.sample(t - off[:, 7]) + off[:, :7]

    def at(self, t: float) -> np.ndarray:
        """The setpoint (7,) [rad] at one time t [s], as `sample` gives it: the servo cycle's path,
        in plain floats where `sample` pays numpy's per-call cost for every blend's masks."""
        for rise, fall in reversed(self.blends):  # the newest blend that has begun is in force
            if t >= rise.t0:
                if t <= rise.t1:
                    off = rise.at(t)
                elif t <= fall.t1:
                    off = fall.at(t)
                else:
                    break
                return self.traj.at(t - float(off[7])) + off[:7]
        return self.traj.at(t)

    def state_at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The setpoints' position [rad], rate [rad/s] and acceleration [rad/s^2] at t [s], the
        corrections included (central differences one servo period apart): where a new stroke starts."""
        h = self.period_s
        before, now, after = self.sample(np.array([t - h, t, t + h]))
        return now, (after - before) / (2.0 * h), (after - 2.0 * now + before) / h**2

    def correct(self, pred: BallPrediction, now: float) -> str:
        """Move the stroke to the prediction's hit; "" if done, else why not."""
        if not self.strike or pred.ball_id != self.traj.cmd.ball_id:
            return "not_this_stroke"
        cfg, cmd = self.cfg, self.traj.cmd
        if pred.t_hit - now < cfg.min_lead_s:
            return "late"
        dp = np.asarray(pred.p_hit) - np.asarray(cmd.p_hit)
        dt = pred.t_hit - cmd.t_hit
        if np.linalg.norm(dp) > cfg.max_move_m or abs(dt) > cfg.max_shift_s:
            return "too_far"
        if self.in_force is not None and (
            np.linalg.norm(dp - self.in_force[0]) < cfg.deadband_m and abs(dt - self.in_force[1]) < cfg.deadband_s
        ):
            return "unchanged"  # late in a flight most predictions agree to a millimetre: no new blend
        target = np.concatenate([self.gain @ np.concatenate([dp, np.zeros(2)]), [dt]])
        blend = self._blend_to(target, pred.t_hit, now)
        if not self._within_limits(blend, now):
            return "limits"
        self._add(blend)
        self.in_force = (dp, dt)
        return ""

    def carry_over(self, previous: CorrectedStroke, t_from: float) -> None:
        """Take over from the setpoints of `previous` at t_from (not before this command's first
        knot) without a jump: their difference to this command's knots (value, rate, acceleration)
        fades out by this one's hit (or end)."""
        h = self.period_s
        t_from = max(t_from, float(self.traj.t_start))
        ts = t_from + h * np.arange(3.0)
        diff = previous.sample(ts) - self.traj.sample(ts)  # forward differences from t_from
        value, rate, acc = diff[0], (diff[1] - diff[0]) / h, (diff[2] - 2.0 * diff[1] + diff[0]) / h**2
        if np.max(np.abs(value)) < 1e-9 and np.max(np.abs(rate)) < 1e-9:
            return
        t_to = self.traj.cmd.t_hit if self.strike else self.t_end
        t_to = max(t_to, t_from + self.cfg.min_lead_s)
        start = [np.append(value, 0.0), np.append(rate, 0.0), np.append(acc, 0.0)]
        zero = np.zeros(WIDTH)
        # a hold (one knot), or a strike whose hit is its last knot, ends where the fade does: the
        # second quintic then has a length of its own, never zero (a singular system)
        rest = _rest(t_to, max(self.t_end, t_to + self.cfg.min_lead_s), zero)
        self._add((Quintic.between(t_from, t_to, *start, zero, zero, zero), rest))

    def _add(self, blend: tuple[Quintic, Quintic]) -> None:
        """A blend in force from its start on; the last few stay for the setpoints just before it."""
        self.blends = [*self.blends[-(KEPT - 1) :], blend]

    def _blend_to(self, target: np.ndarray, t_to: float, now: float) -> tuple[Quintic, Quintic]:
        value, rate, acc = (self.offsets(np.array([now]), k)[0] for k in range(3))
        zero = np.zeros(WIDTH)
        rise = Quintic.between(now, t_to, value, rate, acc, target, zero, zero)
        return rise, _rest(t_to, max(self.t_end, t_to + self.cfg.min_lead_s), target)

    def _within_limits(self, blend: tuple[Quintic, Quintic], now: float) -> bool:
        """The corrected setpoints from now to the end, within limit_share of the joints' speed and
        acceleration limits, or within what the command itself asks there if that is more."""
        h = self.period_s
        ts = np.arange(now - 2.0 * h, blend[1].t1 + h, h)
        plain = self.traj.sample(ts)
        corrected = self.sample(ts, [*self.blends, blend])
        arm = self.arm

        def peak(q: np.ndarray) -> float:
            dq = np.diff(q, axis=0) / h
            ddq = np.diff(dq, axis=0) / h
            return max(float(np.max(np.abs(dq) / arm.dq_max)), float(np.max(np.abs(ddq) / arm.ddq_max)))

        return peak(corrected) <= max(self.cfg.limit_share, peak(plain)) + 1e-9


def _rest(t0: float, t1: float, start: np.ndarray) -> Quintic:
    """From `start` at rest at t0 to zero at rest at t1."""
    zero = np.zeros(WIDTH)
    return Quintic.between(t0, t1, start, zero, zero, zero, zero, zero)
