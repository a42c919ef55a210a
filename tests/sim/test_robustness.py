"""Worlds drawn for the robustness check stay in the issue's ranges; the targets read a summary."""

from __future__ import annotations

import json

import numpy as np

from ttbot.sim.robustness import NOISES, check_targets, draw_world


def test_drawn_worlds_stay_in_the_ranges_and_differ(cfg):
    base = cfg.sim.world
    rng = np.random.default_rng(0)
    worlds = [draw_world(base, cfg.physics.table.restitution, rng) for _ in range(200)]
    drag = np.array([w.k_d_scale for w in worlds]) / base.k_d_scale
    assert drag.min() >= 0.7 and drag.max() <= 1.3 and drag.std() > 0.1
    table = np.array([w.table_restitution_scale for w in worlds]) * cfg.physics.table.restitution
    assert table.max() <= 0.99  # the true table never returns more than it gets
    bias = np.array([w.racket_bias_deg for w in worlds]) - np.array(base.racket_bias_deg)
    assert np.abs(bias).max() <= 3.0
    for name in NOISES:
        scale = np.array([getattr(w, name) for w in worlds]) / max(getattr(base, name), 1e-12)
        assert scale.min() >= 0.5 - 1e-9 and scale.max() <= 1.5 + 1e-9
    rubber = np.array([[e for _, e in w.racket_restitution_table] for w in worlds])
    ratio = rubber / np.array([e for _, e in base.racket_restitution_table])
    assert ratio.min() >= 0.9 and ratio.max() <= 1.1


def test_the_targets_are_the_issues():
    def summary(xy_err, full_err, full_std, none_std, noise, model, hits) -> dict:
        row = {"n": 300, "mean_y": 1.6, "std_y": 0.1, "mean_error": 0.0, "hit_rate": 1.0}
        return {
            "noise_floor_std_y": noise,
            "model_floor_std_y": model,
            "conditions": {
                "none": {**row, "std_y": none_std},
                "xy": {**row, "mean_error": xy_err},
                "full": {**row, "mean_error": full_err, "std_y": full_std, "hit_rate": hits},
            },
        }

    met = check_targets(summary(np.float64(0.01), 0.01, 0.09, 0.15, 0.05, 0.08, 0.99))
    assert all(met.values()) and json.dumps(met)  # numpy figures in, plain bools out
    missed = check_targets(summary(0.03, 0.01, 0.11, 0.15, 0.05, 0.08, 0.97))
    assert missed == {
        "xy_mean_error": False,
        "full_mean_error": True,
        "full_std_vs_none": False,
        "full_std_vs_model_floor": False,
        "full_hit_rate": False,
    }


def test_the_spread_target_counts_only_where_none_is_well_above_the_noise_floor():
    row = {"n": 300, "mean_y": 1.6, "std_y": 0.1, "mean_error": 0.0, "hit_rate": 1.0}
    near_noise = {
        "noise_floor_std_y": 0.05,
        "model_floor_std_y": 0.06,
        "conditions": {"none": {**row, "std_y": 0.06}, "xy": row, "full": {**row, "std_y": 0.058}},
    }
    assert check_targets(near_noise)["full_std_vs_none"]  # 0.06 < 1.3 x 0.05: nothing much to learn
    far_above = {**near_noise, "noise_floor_std_y": 0.03}
    assert not check_targets(far_above)["full_std_vs_none"]  # 0.058 > 0.7 x 0.06
