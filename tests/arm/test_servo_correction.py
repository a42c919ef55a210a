"""The servo's own correction of the stroke in force: the racket meets the newer prediction's
ball, at its time, with the planned face and velocity; the setpoints stay smooth; what it
cannot do is refused with a reason and leaves the stroke as it was."""

from __future__ import annotations

import numpy as np
import pytest

from tests.services.intents import BALL, NORMAL, RADIUS, SPEED, recover_intent, strike_intent
from ttbot.arm.kinematics import ArmModel
from ttbot.arm.servo_correction import CorrectedStroke
from ttbot.arm.strike import face_centre, plan_recovery, plan_strike
from ttbot.arm.stroke_path import PlannedStroke
from ttbot.bus.messages import BallPrediction
from ttbot.config import config_dir
from ttbot.settings import Config

PERIOD = 0.004
T_HIT = 0.4


@pytest.fixture(scope="module")
def arm(cfg) -> ArmModel:
    return ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())


def planned(
    arm: ArmModel,
    t0: float = 0.0,
    q0: np.ndarray | None = None,
    dq0: np.ndarray | None = None,
    ball: np.ndarray = BALL,
    t_hit: float = T_HIT,
    ball_id: int = 3,
    ddq0: np.ndarray | None = None,
) -> PlannedStroke:
    """The stroke for a strike intent at `ball` at t_hit, from (q0, dq0, ddq0) at t0 (default: at rest, waiting)."""
    q0 = arm.q_wait if q0 is None else q0
    dq0 = np.zeros(7) if dq0 is None else dq0
    intent = strike_intent(0.0, ahead_s=t_hit, ball=ball, ball_id=ball_id)
    centre = face_centre(ball, NORMAL, RADIUS)
    strike = plan_strike(arm, t0, q0, dq0, t_hit, centre, NORMAL, SPEED * NORMAL, ddq0=ddq0)
    return PlannedStroke(intent, strike)


def stroke(arm: ArmModel, cfg: Config, traj: PlannedStroke | None = None) -> CorrectedStroke:
    return CorrectedStroke(planned(arm) if traj is None else traj, arm, cfg.servo_correction, PERIOD)


def prediction(ball=BALL, t_hit=T_HIT, ball_id=3, t_capture=0.1) -> BallPrediction:
    return BallPrediction(
        t=0.1,
        ball_id=ball_id,
        t_hit=t_hit,
        p_hit=tuple(ball),
        v_in=(0.0, -5.0, 0.0),
        w_in=(0.0, 0.0, 0.0),
        covariance=(0.0,) * 36,
        t_capture=t_capture,
    )


def racket_velocity(arm, s: CorrectedStroke, t: float) -> np.ndarray:
    q = s.sample(np.array([t - PERIOD, t, t + PERIOD]))
    return arm.jacobian(q[1])[:3] @ ((q[2] - q[0]) / (2 * PERIOD))


def test_a_correction_puts_the_face_on_the_new_ball_at_its_time_with_the_planned_face_and_velocity(arm, cfg):
    s = stroke(arm, cfg)
    planned_v = racket_velocity(arm, s, T_HIT)
    moved, later = BALL + np.array([0.02, 0.0, -0.015]), T_HIT + 0.006
    assert s.correct(prediction(moved, later), now=0.2) == ""
    centre, normal = arm.racket(s.at(later))
    assert np.linalg.norm(centre - face_centre(moved, NORMAL, RADIUS)) < 0.002  # on the new ball
    assert np.degrees(np.arccos(np.clip(normal @ NORMAL, -1, 1))) < 1.0  # the face does not turn
    assert np.linalg.norm(racket_velocity(arm, s, later) - planned_v) < 0.05  # the planned stroke
    assert s.at(s.t_end + 0.1) == pytest.approx(arm.q_wait, abs=1e-6)  # back in the waiting posture


def test_the_setpoints_stay_smooth_through_successive_corrections(arm, cfg):
    s = stroke(arm, cfg)
    ts = np.arange(0.0, s.t_end, PERIOD)
    before = s.sample(ts)
    assert s.correct(prediction(BALL + np.array([0.015, 0.0, 0.0])), now=0.2) == ""
    assert s.correct(prediction(BALL + np.array([0.03, 0.0, 0.01]), T_HIT + 0.004), now=0.25) == ""
    after = s.sample(ts)
    assert np.allclose(after[ts <= 0.2], before[ts <= 0.2])  # nothing changes in the past
    dq = np.diff(after, axis=0) / PERIOD
    assert np.abs(np.diff(dq, axis=0)).max() / PERIOD <= arm.ddq_max.max()  # no jump in velocity
    assert np.all(np.abs(dq) <= arm.dq_max * 1.001)


@pytest.mark.parametrize(
    ("pred", "now", "why"),
    [
        (prediction(ball_id=4), 0.2, "not_this_stroke"),
        (prediction(t_hit=T_HIT), T_HIT - 0.01, "late"),
        (prediction(BALL + np.array([0.08, 0.0, 0.0])), 0.2, "too_far"),
        (prediction(t_hit=T_HIT + 0.05), 0.2, "too_far"),
        (prediction(BALL + np.array([0.0, 0.0, 0.045])), T_HIT - 0.035, "limits"),
    ],
)
def test_what_it_cannot_do_is_refused_with_a_reason_and_the_stroke_stays(arm, cfg, pred, now, why):
    s = stroke(arm, cfg)
    ts = np.arange(0.0, s.t_end, PERIOD)
    before = s.sample(ts)
    assert s.correct(pred, now) == why
    assert np.array_equal(s.sample(ts), before)


def test_a_recovery_is_never_corrected(arm, cfg):
    strike = planned(arm).strike
    back = PlannedStroke(recover_intent(), plan_recovery(arm, 0.2, strike.at(0.2), strike.at(0.2, 1)))
    assert stroke(arm, cfg, back).correct(prediction(), 0.25) == "not_this_stroke"


def test_a_new_command_takes_over_without_a_jump_and_what_was_corrected_fades_into_it(arm, cfg):
    first = stroke(arm, cfg)
    moved = BALL + np.array([0.02, 0.0, 0.01])
    assert first.correct(prediction(moved), now=0.15) == ""
    t0 = 0.2  # a new stroke for the moved ball, branched from the uncorrected path (planned before the correction)
    plain = first.traj.strike
    second = stroke(arm, cfg, planned(arm, t0, plain.at(t0), plain.at(t0, 1), ball=moved))
    second.carry_over(first, t0)
    ts = t0 + PERIOD * np.arange(3.0)
    gap = second.sample(ts) - first.sample(ts)
    assert np.abs(gap[0]).max() < 1e-9 and np.abs(gap).max() < 5e-4  # the setpoint goes on where it was
    assert second.at(T_HIT) == pytest.approx(second.traj.at(T_HIT), abs=1e-9)  # by the hit: the new stroke alone
    centre, _ = arm.racket(second.at(T_HIT))
    assert np.linalg.norm(centre - face_centre(moved, NORMAL, RADIUS)) < 0.005


def test_a_correction_right_at_the_take_over_starts_from_the_carried_setpoints(arm, cfg):
    first = stroke(arm, cfg)
    moved = BALL + np.array([0.02, 0.0, 0.01])
    assert first.correct(prediction(moved), now=0.15) == ""
    t0 = 0.2
    plain = first.traj.strike
    second = stroke(arm, cfg, planned(arm, t0, plain.at(t0), plain.at(t0, 1)))  # planned from an older prediction
    second.carry_over(first, t0)
    assert second.correct(prediction(moved), t0) == ""  # the newest prediction, at once
    ts = t0 + PERIOD * np.arange(3.0)
    assert np.abs(second.sample(ts) - first.sample(ts)).max() < 5e-4  # no jump: it starts where the setpoint is
    centre, _ = arm.racket(second.at(T_HIT))
    assert np.linalg.norm(centre - face_centre(moved, NORMAL, RADIUS)) < 0.003


def test_the_servo_cycles_setpoint_is_the_sampled_one_through_every_blend(arm, cfg):
    s = stroke(arm, cfg)
    assert s.correct(prediction(BALL + np.array([0.015, 0.0, 0.0])), now=0.2) == ""
    assert s.correct(prediction(BALL + np.array([0.03, 0.0, 0.01]), T_HIT + 0.004), now=0.25) == ""
    ts = np.concatenate([np.arange(-0.05, s.t_end + 0.1, PERIOD / 3), [0.2, 0.25, T_HIT, T_HIT + 0.004, s.t_end]])
    assert np.array([s.at(t) for t in ts]) == pytest.approx(s.sample(ts), abs=1e-12)


def test_a_prediction_within_the_deadband_of_the_correction_in_force_changes_nothing(arm, cfg):
    s = stroke(arm, cfg)
    moved = BALL + np.array([0.02, 0.0, 0.0])
    assert s.correct(prediction(moved), now=0.2) == ""
    blends = list(s.blends)
    assert s.correct(prediction(moved + np.array([0.0005, 0.0, 0.0]), T_HIT + 0.0002), now=0.21) == "unchanged"
    assert s.blends == blends
    assert s.correct(prediction(moved + np.array([0.002, 0.0, 0.0])), now=0.22) == ""  # beyond it: corrected


def test_a_stroke_planned_from_the_corrected_setpoints_in_force_takes_over_with_little_to_fade(arm, cfg):
    """The arm plans a new stroke from state_at(t0) of the stroke in force (its corrections
    included): it starts where the setpoints are, at their rate and acceleration, so the take-over
    fades far less than for a stroke planned from the uncorrected path, and the new stroke alone
    meets its ball."""
    first = stroke(arm, cfg)
    moved = BALL + np.array([0.02, 0.0, 0.01])
    assert first.correct(prediction(moved), now=0.15) == ""
    t0 = 0.3
    q0, dq0, ddq0 = first.state_at(t0)
    ts = np.array([t0 - PERIOD, t0, t0 + PERIOD])
    q = first.sample(ts)
    assert q0 == pytest.approx(q[1], abs=1e-12) and dq0 == pytest.approx((q[2] - q[0]) / (2 * PERIOD))
    assert np.max(np.abs(q0 - first.traj.at(t0))) > 1e-3  # the corrected setpoint, not the plan's
    further = moved + np.array([0.0, 0.0, 0.03])
    plain = first.traj.strike
    faded = []  # how far the racket, as played, strays from the new stroke's own path [m]
    for start in ((q0, dq0, ddq0), (plain.at(t0), plain.at(t0, 1), plain.at(t0, 2))):
        second = stroke(arm, cfg, planned(arm, t0, start[0], start[1], ball=further, ddq0=start[2]))
        second.carry_over(first, t0)
        path = np.arange(t0, T_HIT, PERIOD)
        faded.append(max(np.linalg.norm(arm.racket(second.at(t))[0] - arm.racket(second.traj.at(t))[0]) for t in path))
        assert np.abs(second.sample(ts[1:]) - first.sample(ts[1:])).max() < 5e-4  # no jump either way
        centre, _ = arm.racket(second.at(T_HIT))
        assert np.linalg.norm(centre - face_centre(further, NORMAL, RADIUS)) < 0.003
    from_state, from_plan = faded
    assert from_state < 0.002 and from_state < 0.2 * from_plan, faded
