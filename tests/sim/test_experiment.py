"""The paper's experiment in simulation: the targets on config/scenarios/paper.toml."""

from __future__ import annotations

import json

import pytest

from ttbot.config import config_dir
from ttbot.settings import load_config
from ttbot.sim.ball_states import load_ball_states
from ttbot.sim.experiment import run_experiment
from ttbot.tools.cli import main


@pytest.fixture(scope="module")
def paper(shared_data):
    cfg = load_config([config_dir() / "scenarios" / "paper.toml"])
    balls = load_ball_states(shared_data / cfg.sim.ball_states).towards_robot()
    return run_experiment(cfg, balls).summary()


def test_without_compensation_the_returns_land_long_like_the_papers(paper):
    none = paper["conditions"]["none"]
    assert 0.2 < none["mean_y"] - 1.6 < 0.4  # paper: +0.28 m
    assert 0.1 < none["std_y"] < 0.2  # paper: 0.148 m


def test_xy_and_full_compensation_remove_the_bias(paper):
    for law in ("xy", "full"):
        assert paper["conditions"][law]["mean_error"] <= 0.02  # paper, xy: 0.0338 m


def test_full_compensation_also_shrinks_the_spread_towards_the_floors(paper):
    full, none = paper["conditions"]["full"], paper["conditions"]["none"]
    assert full["std_y"] <= 0.7 * none["std_y"]  # the paper's target
    assert full["std_y"] <= 1.25 * paper["model_floor_std_y"]
    assert full["hit_rate"] >= 0.98


def test_the_noise_floor_is_below_everything_learning_reaches(paper):
    """The noise floor plans on the true ball and the world's physics: no condition beats it."""
    noise = paper["noise_floor_std_y"]
    assert noise < paper["model_floor_std_y"]
    for regime in (paper["conditions"], paper["spin_seen"]):
        assert all(row["std_y"] > noise for row in regime.values())


def test_with_the_spin_seen_full_compensation_still_shrinks_the_spread(paper):
    seen = paper["spin_seen"]
    assert seen["full"]["std_y"] <= 0.9 * seen["none"]["std_y"]  # the tracker's error is unlearnable
    assert seen["full"]["mean_error"] <= 0.02


def test_every_condition_ran_its_returns(paper):
    assert set(paper["conditions"]) == {"none", "y", "xy", "full"}
    assert all(c["n"] == 300 for c in paper["conditions"].values())


@pytest.mark.usefixtures("shared_data")
def test_experiment_command_prints_the_table_and_json(capsys, tmp_path):
    sets = [
        "sim.experiment.offline_returns=30",
        "sim.experiment.returns_per_condition=20",
        "sim.experiment.conditions=['none','full']",
        "sim.experiment.learnable.returns=300",
    ]
    args = ["experiment", "--json", "--plot", str(tmp_path), "--learnable"]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(lines[-1])
    assert set(summary) == {"noise_floor_std_y", "model_floor_std_y", "conditions", "spin_seen", "learnable_floor"}
    assert set(summary["conditions"]["full"]) == {"n", "mean_y", "std_y", "mean_error", "hit_rate"}
    assert any(line.startswith("full ") for line in lines)
    assert set(summary["learnable_floor"]) == {"conditions", "spin_seen"}
    assert [line.split(":")[0] for line in lines if line.startswith("learnable floor")] == [
        "learnable floor (spin seen",  # the default world's planner uses the spin estimate; the side regime too
        "learnable floor (spin seen",
    ]
    assert {p.name for p in tmp_path.iterdir()} == {
        "landing_none.png",
        "landing_full.png",
        "error_surface.png",
        "spread.png",
    }


@pytest.mark.usefixtures("shared_data")
def test_the_experiment_can_perceive_p_rein_through_the_real_tracker(shared_data):
    import numpy as np

    from ttbot.sim.experiment import Session

    cfg = load_config([], ["sim.world.perception=tracker"])
    balls = load_ball_states(shared_data / cfg.sim.ball_states).towards_robot()
    session = Session(cfg, balls, cfg.physics, seed=1)
    errors = []
    for _ in range(20):
        start, true = session._incoming()
        seen = session._perceive(start, true)
        if seen is not None:
            errors.append(np.hypot(*(seen.p - true.p)[[0, 2]]))
    assert len(errors) >= 15
    assert np.median(errors) < 0.03  # the tracker's prediction 150 ms ahead, matched world


@pytest.mark.parametrize("perception", ["tracker", "noise"])
@pytest.mark.usefixtures("shared_data")
def test_the_planner_sees_the_spin_estimate_exactly_when_the_robot_would(shared_data, perception):
    """strategy.use_spin_estimate decides, in the experiment as in the strategy service, whether
    the plan uses the perceived spin: the experiment shows what the robot runs."""
    import numpy as np

    from ttbot.sim.experiment import Session

    spins = {}
    for use in (True, False):
        cfg = load_config([], [f"sim.world.perception={perception}", f"strategy.use_spin_estimate={str(use).lower()}"])
        balls = load_ball_states(shared_data / cfg.sim.ball_states).towards_robot()
        session = Session(cfg, balls, cfg.physics, seed=4)
        seen = [session._perceive(*session._incoming()) for _ in range(10)]
        spins[use] = np.array([s.w for s in seen if s is not None])
    assert len(spins[True]) >= 8 and len(spins[False]) >= 8
    assert np.all(spins[False] == 0.0)
    assert np.median(np.linalg.norm(spins[True], axis=1)) > 10.0  # the data set's balls spin at tens of rad/s


@pytest.mark.usefixtures("shared_data")
def test_only_returns_landing_on_the_far_half_are_learned_from(shared_data, monkeypatch):
    """The landing cameras (and the tracker's landing events) see the opponent's half only: a
    return off the table or on the robot's own half leaves no record, since its 'residual' of
    metres would be read as a smooth landing error by the estimator."""
    import numpy as np

    from ttbot.sim.experiment import Condition, Session
    from ttbot.sim.world import Outcome, World

    cfg = load_config([config_dir() / "scenarios" / "paper.toml"])
    balls = load_ball_states(shared_data / cfg.sim.ball_states).towards_robot()
    session = Session(cfg, balls, cfg.physics, seed=2)
    cond = Condition(np.array([1.6, 0.4]))
    outcomes = iter(
        [
            Outcome("off_table", np.array([0.2, 1.9]), np.array([0.2, 1.9])),  # long, past the end line
            Outcome("off_table", np.array([0.1, -2.3]), np.array([0.1, -2.3])),  # back over the robot
            Outcome("landed", np.array([0.0, -0.4]), np.array([0.0, -0.4])),  # on its own half
            Outcome("landed", np.array([0.05, 0.5]), np.array([0.05, 0.5])),  # a real landing
        ]
    )
    monkeypatch.setattr(World, "execute", lambda self, true, racket, rng: next(outcomes))
    for _ in range(4):
        session.play("none", cond)
    assert cond.attempts == 4
    assert len(session.learner.memory) == 1
