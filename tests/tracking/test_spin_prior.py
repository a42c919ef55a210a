"""The set-up's spin prior chosen on recorded flights: a wider one where the flights show their
spin, the config's where a wider one does not beat it beyond the noise."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tests.tracking.test_evaluation import recorded
from ttbot.physics.model import BallState
from ttbot.tracking.spin_prior import choose_spin_prior


def _flights(cfg, spin_radps: float, n: int) -> list:
    """Model flights towards the robot with a back- or topspin of about spin_radps, 2 mm noise."""
    rng = np.random.default_rng(3)
    out = []
    for i in range(n):
        w = [spin_radps * rng.choice([-1.0, 1.0]) * rng.uniform(0.8, 1.2), rng.normal(0, 30), rng.normal(0, 30)]
        start = BallState.of(0.0, [rng.uniform(-0.3, 0.3), 1.2, 0.3], [0.0, -rng.uniform(6.5, 7.5), 0.8], w)
        out.append(replace(recorded(cfg, start, 0.6, sigma_m=0.002, seed=i), name=f"{i:03d}.csv"))
    return out


@pytest.fixture
def narrow(cfg):
    return replace(cfg.tracker, sigma_spin0_radps=50.0)


def test_a_prior_too_narrow_for_the_flights_spins_is_widened(cfg):
    """100 rad/s spins, where the lift is still about linear and shows them: a 2 rad/s prior
    cannot learn them, 150 rad/s can (on model flights: 2.2 against 1.5 cm)."""
    tight = replace(cfg.tracker, sigma_spin0_radps=2.0)
    choice = choose_spin_prior(_flights(cfg, 100.0, 20), cfg.physics, tight, -1.2, candidates=(150.0,))
    assert choice.flights == 20
    assert choice.medians_m[150.0] < 0.85 * choice.medians_m[2.0]
    assert choice.beats_config[150.0] >= 0.9 and choice.beats_config[2.0] == 0.0
    assert choice.sigma_spin0_radps == 150.0


def test_light_spins_keep_the_configured_prior(cfg, narrow):
    choice = choose_spin_prior(_flights(cfg, 20.0, 6), cfg.physics, narrow, -1.2, candidates=(500.0,))
    assert choice.sigma_spin0_radps == 50.0
    assert choice.tracker(narrow) == narrow
    assert choice.overlay() == "[tracker]\nsigma_spin0_radps = 50"


def test_too_few_flights_choose_nothing_and_no_candidate_is_an_error(cfg, narrow):
    assert choose_spin_prior(_flights(cfg, 20.0, 2), cfg.physics, narrow, -1.2) is None
    with pytest.raises(ValueError):
        choose_spin_prior(_flights(cfg, 20.0, 3), cfg.physics, narrow, -1.2, candidates=())


def test_flights_of_the_same_file_name_in_two_folders_all_count(cfg, narrow):
    same = [replace(f, name="001.csv") for f in _flights(cfg, 20.0, 4)]
    assert choose_spin_prior(same, cfg.physics, narrow, -1.2, candidates=(500.0,)).flights == 4
