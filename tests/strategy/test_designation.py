"""Designation policies and the tie rules."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ttbot.strategy.designation import IndexSchedule, designate, to_world
from ttbot.strategy.region import LandingRegion, RegionConfig

SQUARE = RegionConfig(
    vertices_yz_m=((1.5, 0.2), (2.1, 0.2), (2.1, 0.6), (1.5, 0.6)), comfort_yz_m=(1.8, 0.4), apex_height=0.6
)


def test_equally_far_corners_are_decided_by_the_racket_waiting_position(cfg):
    region = LandingRegion.of(SQUARE)
    rng = np.random.default_rng(0)
    des = replace(cfg.strategy.designation, waiting_racket_xy_m=(0.5, -1.5))
    point = designate(region, 0.8, des, cfg.frames.landing, rng)
    corners = region.contour(0.8)
    world = np.array([to_world(cfg.frames.landing, c)[:2] for c in corners])
    farthest = corners[np.argmax(np.linalg.norm(world - [0.5, -1.5], axis=1))]
    assert point == pytest.approx(farthest)


def test_a_tie_left_by_both_rules_is_drawn_reproducibly(cfg):
    region = LandingRegion.of(SQUARE)
    # on the square's axis (world x = 0.4 - Z = 0) the two far corners are equally far from it
    des = replace(cfg.strategy.designation, waiting_racket_xy_m=(0.0, 5.0))
    draws = [tuple(designate(region, 0.8, des, cfg.frames.landing, np.random.default_rng(seed))) for seed in range(20)]
    assert len(set(draws)) == 2
    again = [tuple(designate(region, 0.8, des, cfg.frames.landing, np.random.default_rng(seed))) for seed in range(20)]
    assert draws == again


def test_random_contour_points_have_the_wanted_index(cfg):
    region = LandingRegion.of(cfg.strategy.region)
    des = replace(cfg.strategy.designation, selection="random_contour")
    rng = np.random.default_rng(1)
    points = np.array([designate(region, 0.7, des, cfg.frames.landing, rng) for _ in range(200)])
    assert region.cid(points) == pytest.approx(np.full(200, 0.7), abs=1e-9)
    assert np.ptp(points[:, 0]) > 0.3 and np.ptp(points[:, 1]) > 0.1  # spread around the contour


def test_far_from_opponent_picks_the_contour_point_away_from_them(cfg):
    region = LandingRegion.of(cfg.strategy.region)
    des = replace(cfg.strategy.designation, selection="far_from_opponent")
    rng = np.random.default_rng(2)
    left, right = np.array([-0.5, 0.7]), np.array([0.5, 0.7])  # beside the region, level with P_OO
    a = to_world(cfg.frames.landing, designate(region, 0.9, des, cfg.frames.landing, rng, opponent_xy=left))
    b = to_world(cfg.frames.landing, designate(region, 0.9, des, cfg.frames.landing, rng, opponent_xy=right))
    assert a[0] > 0.1 and b[0] < -0.1  # the other side of the table from the opponent


def test_the_index_schedule_follows_its_policy(cfg):
    rng = np.random.default_rng(3)
    comp = cfg.strategy.competitive
    assert IndexSchedule(comp).next(rng) == comp.cid
    seq = IndexSchedule(replace(comp, index_policy="sequence"))
    assert [seq.next(rng) for _ in range(5)] == [*comp.sequence, comp.sequence[0]]
    drawn = [IndexSchedule(replace(comp, index_policy="range")).next(rng) for _ in range(100)]
    assert min(drawn) >= comp.cid_range[0] and max(drawn) <= comp.cid_range[1]
