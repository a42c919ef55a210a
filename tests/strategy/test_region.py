"""Landing region and competitiveness index: the paper's pyramid and its four experiment points."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ttbot.errors import ConfigError, PlanningRefusal
from ttbot.settings import load_config
from ttbot.strategy.designation import to_world
from ttbot.strategy.planner import Planner
from ttbot.strategy.region import LandingRegion, RegionConfig


@pytest.fixture
def region(cfg) -> LandingRegion:
    return LandingRegion.of(cfg.strategy.region)


def test_cid_is_one_over_e_at_p_oo_and_one_on_the_boundary(region):
    assert region.cid(region.p_oo) == pytest.approx(math.exp(-1))
    for a, b in zip(region.vertices, np.roll(region.vertices, -1, axis=0), strict=True):
        assert region.cid(0.3 * a + 0.7 * b) == pytest.approx(1.0)
    assert region.height(region.p_oo) == pytest.approx(0.6)


def test_cid_grows_monotonically_from_p_oo_to_each_vertex(region):
    for vertex in region.vertices:
        cids = [float(region.cid(region.p_oo + s * (vertex - region.p_oo))) for s in np.linspace(0, 1, 11)]
        assert np.all(np.diff(cids) > 0)


@pytest.mark.parametrize(
    ("cid", "y", "z"), [(0.5134, 1.70, 0.40), (0.5580, 1.65, 0.40), (0.6065, 1.60, 0.40), (0.6592, 1.55, 0.40)]
)
def test_designation_reproduces_the_papers_four_experiment_points(cfg, cid, y, z):
    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing)
    got_cid, yz = planner.target(load_config(["config/modes/competitive.toml"]).mode, cid, None)
    assert got_cid == cid
    assert yz == pytest.approx([y, z], abs=5e-4)  # the paper prints two decimals
    world = to_world(cfg.frames.landing, yz)
    assert world[2] == pytest.approx(0.0, abs=1e-12) and 0.0 < world[1] < 1.37  # on the opponent's half


def test_the_index_of_a_designated_point_is_the_wanted_one(region):
    for cid in np.linspace(math.exp(-1), 1.0, 9):
        for point in region.contour(cid):
            assert region.cid(point) == pytest.approx(cid, abs=1e-12)


def test_an_index_outside_one_over_e_to_one_is_refused(region):
    with pytest.raises(PlanningRefusal) as err:
        region.contour(0.2)
    assert err.value.reason == "cid_out_of_range"


def test_any_convex_polygon_works_and_a_concave_one_is_rejected():
    hexagon = RegionConfig(
        vertices_yz_m=tuple(
            (1.8 + 0.4 * math.cos(a), 0.4 + 0.3 * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 7)[:-1]
        ),
        comfort_yz_m=(1.8, 0.4),
        apex_height=0.6,
    )
    assert LandingRegion.of(hexagon).cid(np.array([1.8, 0.4])) == pytest.approx(math.exp(-1))
    with pytest.raises(ConfigError, match=r"strategy\.region\.vertices_yz_m: expected a convex polygon"):
        load_config(
            [], ["strategy.region.vertices_yz_m=[[1.3, 0.4], [1.9, 0.3], [2.4, 0.4], [1.9, 0.65], [1.9, 0.15]]"]
        )
    with pytest.raises(ConfigError, match="P_OO is not strictly inside"):
        load_config([], ["strategy.region.comfort_yz_m=[2.6, 0.4]"])
