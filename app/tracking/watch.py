"""The tracker service's core: observations in; tracks, hitting-plane predictions and landings out.

One ball is in play at a time (a rally has one ball). Each new track gets a new ball id. A
ball flying towards the robot (v_y < 0) gets a hitting-plane prediction (the paper's P_rein)
with every observation; a ball flying away (a return) reports its first table contact on the
opponent's half as a landing event, which is what the strategy engine learns from.
"""

from __future__ import annotations

import numpy as np

from ttbot.bus.messages import BallLanding, BallObservation, BallPrediction, BallTrack, Message
from ttbot.physics.model import PhysicsParams
from ttbot.tracking.filter import BallTracker, TrackerConfig
from ttbot.tracking.hitting import HittingConfig, predict_hit


class BallWatch:
    """Feed `observe` with every observation; it returns the messages to publish."""

    def __init__(self, physics: PhysicsParams, tracker: TrackerConfig, hitting: HittingConfig) -> None:
        self.tracker = BallTracker(physics, tracker)
        self.hitting = hitting
        self.ball_id = 0
        self._track = 0  # the tracker's start count of the current ball
        self._landed = False
        self.counters = {"observations": 0, "gated": 0, "tracks": 0, "predictions": 0, "landings": 0, "diverged": 0}

    def observe(self, obs: BallObservation) -> list[Message]:
        tr = self.tracker
        self.counters["observations"] += 1
        bounces_before = tr.bounces if tr.active else 0
        accepted = tr.update(obs.t, np.asarray(obs.p, float))
        self.counters["gated"] += not accepted
        self.counters["diverged"] = tr.diverged  # tracks ended: the estimate left what a ball can do
        if not tr.active:
            return []
        if tr.starts != self._track:  # a new track (possibly started again inside update)
            self._track, self._landed = tr.starts, False
            self.ball_id += 1
            self.counters["tracks"] += 1
            bounces_before = 0
        env = {"t_capture": obs.t_capture}
        state, P = tr.state, tr.covariance
        out: list[Message] = [
            BallTrack(
                t=state.t,
                ball_id=self.ball_id,
                state=tuple(np.concatenate([state.p, state.v, state.w]).tolist()),  # Python floats, in one call
                covariance=tuple(P.ravel().tolist()),
                **env,
            )
        ]
        if state.v[1] < 0.0:
            pred = predict_hit(tr, self.hitting.plane_y_m, self.hitting.bounces_allowed)
            if pred is not None:
                self.counters["predictions"] += 1
                out.append(
                    BallPrediction(
                        t=state.t,
                        ball_id=self.ball_id,
                        t_hit=pred.t_hit,
                        p_hit=_vec(pred.p_hit),
                        v_in=_vec(pred.v_in),
                        w_in=_vec(pred.w_in),
                        covariance=tuple(pred.covariance.ravel().tolist()),
                        **env,
                    )
                )
        elif not self._landed and tr.bounces > bounces_before and tr.last_bounce is not None:
            bounce = tr.last_bounce
            if bounce.p[1] > 0.0:
                self._landed = True
                self.counters["landings"] += 1
                out.append(BallLanding(t=bounce.t, ball_id=self.ball_id, p=_vec(bounce.p), on_table=True, **env))
        return out


def _vec(a: np.ndarray) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))
