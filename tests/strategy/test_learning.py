"""Control laws and the learner that keeps the estimator in step with the memory."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tests.strategy.test_memory import record
from ttbot.strategy.learning import Corrector, Learner
from ttbot.strategy.memory import Memory

J = np.array([[0.6, 0.02, 0.0], [0.01, 0.55, 0.25]])  # d(landing x, y) / d V_out


def test_the_y_law_is_the_papers(cfg):
    dv = Corrector("y", 0.5, J, cfg.strategy.learning)(np.array([0.05, 0.2]))
    assert dv == pytest.approx([0.0, -cfg.strategy.learning.k_vy * 0.2 / 0.5, 0.0])


def test_no_law_no_correction(cfg):
    assert Corrector("none", 0.5, J, cfg.strategy.learning)(np.array([0.3, 0.3])) == pytest.approx(np.zeros(3))


def test_the_xy_law_moves_v_y_and_v_z_in_ratio_and_cancels_the_y_error_through_j(cfg):
    learn = cfg.strategy.learning
    dv = Corrector("xy", 0.5, J, learn)(np.array([0.05, 0.2]))
    assert dv[0] == 0.0 and dv[2] / dv[1] == pytest.approx(learn.k_vz / learn.k_vy)
    assert (J @ dv)[1] == pytest.approx(-0.2)


def test_the_full_law_cancels_both_axes_through_j(cfg):
    dv = Corrector("full", 0.5, J, replace(cfg.strategy.learning, k_full=1.0))(np.array([0.05, 0.2]))
    assert J @ dv == pytest.approx([-0.05, -0.2])


def test_gauss_newton_refinement_cancels_a_nonlinear_landing_map(cfg):
    def landing_of(dv):  # a curved map whose Jacobian at 0 is J
        lin = J @ dv
        return np.array([0.0, 0.45]) + lin + np.array([0.0, 0.3 * lin[1] ** 2])

    aim = np.array([0.0, 0.45]) - np.array([0.0, 0.3])
    dv = Corrector("full", 0.5, J, cfg.strategy.learning, landing_of)(np.array([0.0, 0.3]), aim)
    assert landing_of(dv) == pytest.approx(aim, abs=1e-4)


def test_a_corrector_asked_again_starts_from_its_last_answer_and_gives_the_cold_one(cfg):
    calls = []

    def landing_of(dv):
        calls.append(1)
        lin = J @ dv
        return np.array([0.0, 0.45]) + lin + np.array([0.0, 0.3 * lin[1] ** 2])

    learn = cfg.strategy.learning
    warm = Corrector("full", 0.5, J, learn, landing_of)
    warm(np.array([0.0, 0.3]), np.array([0.0, 0.15]))
    n_first = len(calls)
    dp = np.array([0.01, 0.29])  # the next fixed-point iteration asks for nearly the same
    aim = np.array([0.0, 0.45]) - dp
    again = warm(dp, aim)
    n_again = len(calls) - n_first
    cold = Corrector("full", 0.5, J, learn, landing_of)(dp, aim)
    assert n_again < n_first
    assert again == pytest.approx(cold, abs=1e-3)
    assert landing_of(again) == pytest.approx(aim, abs=1e-4)


def test_the_learner_standardises_and_learns_from_every_new_record(cfg):
    learner = Learner(Memory(":memory:"), cfg.strategy.learning)
    assert learner.estimate(np.zeros(10)).confidence == 0.0
    rng = np.random.default_rng(4)
    for i in range(300):
        base = record(i)
        v = base.v_rein + rng.normal(0, 0.5, 3)
        residual = np.array([0.0, 0.25 + 0.1 * (v[1] + 5.0)])  # the error grows with the incoming speed
        learner.add(replace(base, v_rein=v, residual_xy=residual))
    assert learner.estimator.n_tree >= 150  # rebuilt (re-standardised) as the memory grew
    for vy in (-5.5, -5.0, -4.5):
        q = np.array([0.1, 0.3, 0.0, vy, 1.0, 0.0, 0.45, 0.0, 0.0, 0.0])  # no correction yet
        est = learner.estimate(q)
        assert est.confidence > 0.5
        assert est.dp[1] == pytest.approx(0.25 + 0.1 * (vy + 5.0), abs=0.01)


def learned_world(cfg, n: int = 40) -> Learner:
    """A learner that has seen n returns of a world whose residual is (0.01, 0.25) m."""
    learner = Learner(Memory(":memory:"), cfg.strategy.learning)
    for i in range(n):
        learner.add(replace(record(i), residual_xy=np.array([0.01, 0.25])))
    return learner


def test_a_stroke_that_slipped_is_not_learned_and_is_counted(cfg):
    """A landing 30 cm off what a confident estimate expects (the racket off its plan) teaches
    the memory nothing about the world; the estimate there stays."""
    learner = learned_world(cfg)
    q = np.array([0.1, 0.3, 0.0, -5.0, 1.0, 0.0, 0.45, 0.0, 0.0, 0.0])
    assert learner.estimate(q).confidence >= cfg.strategy.learning.min_confidence
    assert not learner.add(replace(record(50), residual_xy=np.array([0.01, -0.05])))
    assert learner.outliers == 1 and len(learner.memory) == 40
    assert learner.add(replace(record(51), residual_xy=np.array([0.02, 0.27])))  # within the gate: learned
    assert learner.estimate(q).dp[1] == pytest.approx(0.25, abs=0.01)


def test_a_world_that_changed_is_learned_after_outlier_run_slips_in_a_row(cfg):
    learner = learned_world(cfg)
    run = cfg.strategy.learning.outlier_run
    changed = [learner.add(replace(record(50 + i), residual_xy=np.array([0.01, 0.0]))) for i in range(run + 2)]
    assert changed == [False] * (run - 1) + [True] * 3
    assert learner.outliers == run - 1


def test_without_a_confident_estimate_every_usable_record_is_learned(cfg):
    learner = Learner(Memory(":memory:"), cfg.strategy.learning)
    assert learner.add(replace(record(0), residual_xy=np.array([0.3, -0.4])))  # the first ever: nothing to gate on
    off = replace(cfg.strategy.learning, outlier_gate_m=0.0)
    learner = Learner(Memory(":memory:"), off)
    for i in range(40):
        learner.add(replace(record(i), residual_xy=np.array([0.01, 0.25])))
    assert learner.add(replace(record(50), residual_xy=np.array([0.01, -0.05]))) and learner.outliers == 0


def test_in_a_noisier_world_the_slip_gate_widens_with_the_innovations(cfg):
    """Landings scattered by 8 cm per axis: a 30 cm innovation is that world's, not a slip
    (about 4 sigma; the gate is 5); the same 30 cm in a world scattered by 1 cm is one."""
    for sigma, slip in ((0.08, False), (0.01, True)):
        learner = Learner(Memory(":memory:"), cfg.strategy.learning)
        rng = np.random.default_rng(2)
        for i in range(60):
            learner.add(replace(record(i), residual_xy=np.array([0.01, 0.25]) + rng.normal(0.0, sigma, 2)))
        outliers = learner.outliers
        learner.add(replace(record(70), residual_xy=np.array([0.01, 0.25 - 0.30])))
        assert (learner.outliers > outliers) == slip


def test_the_level_takes_up_a_step_in_the_world_long_before_the_neighbours_do(cfg):
    """A racket swap moves every landing 6 cm: for hundreds of returns most of a query's nearest
    records are old ones, whatever their recency weight; the level follows within tens of returns."""
    q = np.array([0.1, 0.3, 0.0, -5.0, 1.0, 0.0, 0.45, 0.0, 0.0, 0.0])
    errors = {}
    for follow in ("level", "none"):
        learner = Learner(Memory(":memory:"), replace(cfg.strategy.learning, follow=follow))
        rng = np.random.default_rng(3)
        for i in range(460):
            shift = 0.06 if i >= 400 else 0.0
            base = record(i)
            learner.add(
                replace(
                    base,
                    v_rein=base.v_rein + rng.normal(0.0, 0.5, 3),
                    residual_xy=np.array([0.01, 0.25 + shift]) + rng.normal(0.0, 0.02, 2),
                )
            )
        errors[follow] = abs(learner.estimate(q).dp[1] - 0.31)
    assert errors["level"] < 0.01 < 0.02 < errors["none"]


def test_in_a_steady_world_the_level_costs_the_estimates_little(cfg):
    """Residuals that depend on the incoming speed, in 3 cm noise: the estimates with the level are
    about as close to the truth as without (the level's own noise, 0.16 sigma)."""
    rms = {}
    for follow in ("level", "none"):
        learner = Learner(Memory(":memory:"), replace(cfg.strategy.learning, follow=follow))
        rng = np.random.default_rng(5)
        errors = []
        for i in range(400):
            base = record(i)
            v = base.v_rein + rng.normal(0.0, 0.5, 3)
            truth = 0.1 * (v[1] + 5.0)
            if i >= 200:
                q = np.array([0.1, 0.3, *v, 0.0, 0.45, 0.0, 0.0, 0.0])
                errors.append(learner.estimate(q).dp[1] - truth)
            learner.add(replace(base, v_rein=v, residual_xy=np.array([0.0, truth]) + rng.normal(0.0, 0.03, 2)))
        rms[follow] = float(np.sqrt(np.mean(np.square(errors))))
    assert rms["level"] <= 1.3 * rms["none"] + 0.002


def test_a_restarted_learner_goes_on_from_the_level_and_the_same_estimates(cfg, tmp_path):
    path = tmp_path / "m.sqlite"
    learner = Learner(Memory(path), cfg.strategy.learning)
    rng = np.random.default_rng(8)
    for i in range(120):
        base = record(i)
        shift = 0.05 if i >= 80 else 0.0
        learner.add(replace(base, v_rein=base.v_rein + rng.normal(0.0, 0.5, 3), residual_xy=np.array([0.0, shift])))
    q = np.array([0.1, 0.3, 0.0, -5.0, 1.0, 0.0, 0.45, 0.0, 0.0, 0.0])
    before, level = learner.estimate(q).dp, learner.level.copy()
    learner.memory.close()
    again = Learner(Memory(path), cfg.strategy.learning)
    assert abs(level[1]) > 0.01  # the step is still partly in the level
    assert again.level == pytest.approx(level, abs=0.01 * abs(level[1]) + 1e-9)
    assert again.estimate(q).dp == pytest.approx(before, abs=0.003)
