"""Worlds the estimator was not tuned to, and the experiment's targets checked on each.

Issue 3: the targets must hold on other worlds than the scenario's, "other drag, restitution
and racket bias within +-30 %, +-10 %, +-3 degrees, other noise levels". A world is drawn
around the configured one, every cause at once, each uniformly in its range (seeded):
    true drag              k_d_scale * U(0.7, 1.3)
    table restitution      scale * U(0.9, 1.1)   (the true e stays below 1)
    rubber restitution     every point of the measured curve * U(0.9, 1.1)
    racket attitude bias   each axis + U(-3, 3) deg
    noise levels           each sigma (observation, P_rein, motion, landing) * U(0.5, 1.5)
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ttbot.sim.world import WorldConfig

DRAG_RANGE = (0.7, 1.3)
RESTITUTION_RANGE = (0.9, 1.1)
BIAS_RANGE_DEG = 3.0
NOISE_RANGE = (0.5, 1.5)
NOISES = (
    "observation_sigma_m",
    "perception_sigma_p_m",
    "perception_sigma_v_mps",
    "motion_sigma_speed",
    "motion_sigma_attitude_deg",
    "landing_sigma_m",
)
MAX_TABLE_RESTITUTION = 0.99  # a table returns less than it gets


def draw_world(base: WorldConfig, table_restitution: float, rng: np.random.Generator) -> WorldConfig:
    """One world around `base` (the nominal table restitution bounds the true one below 1)."""
    table_scale = min(
        base.table_restitution_scale * rng.uniform(*RESTITUTION_RANGE), MAX_TABLE_RESTITUTION / table_restitution
    )
    noise = {name: getattr(base, name) * rng.uniform(*NOISE_RANGE) for name in NOISES}
    return replace(
        base,
        k_d_scale=base.k_d_scale * rng.uniform(*DRAG_RANGE),
        table_restitution_scale=table_scale,
        racket_restitution_table=tuple(
            (speed, e * rng.uniform(*RESTITUTION_RANGE)) for speed, e in base.racket_restitution_table
        ),
        racket_bias_deg=tuple(b + rng.uniform(-BIAS_RANGE_DEG, BIAS_RANGE_DEG) for b in base.racket_bias_deg),
        **noise,
    )


SPREAD_TARGET_ABOVE_NOISE = 1.3  # full's spread is held to 0.7 x none's where none's is this far above the noise


def check_targets(summary: dict) -> dict[str, bool]:
    """The experiment's targets on one summary (ExperimentResult.summary()). Full compensation's
    spread against none's counts only where none's spread is at least SPREAD_TARGET_ABOVE_NOISE
    times the noise floor: nearer to it there is little for learning to remove (met otherwise)."""
    c = summary["conditions"]
    learnable = c["none"]["std_y"] >= SPREAD_TARGET_ABOVE_NOISE * summary["noise_floor_std_y"]
    met = {
        "xy_mean_error": c["xy"]["mean_error"] <= 0.02,
        "full_mean_error": c["full"]["mean_error"] <= 0.02,
        "full_std_vs_none": not learnable or c["full"]["std_y"] <= 0.7 * c["none"]["std_y"],
        "full_std_vs_model_floor": c["full"]["std_y"] <= 1.25 * summary["model_floor_std_y"],
        "full_hit_rate": c["full"]["hit_rate"] >= 0.98,
    }
    return {name: bool(ok) for name, ok in met.items()}  # plain bools: they go to JSON
