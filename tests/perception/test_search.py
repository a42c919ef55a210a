"""Where a camera that lost the ball looks for it: where the other cameras see it, moved on."""

from __future__ import annotations

import numpy as np
import pytest

from ttbot.config import config_dir
from ttbot.perception.camera import Camera
from ttbot.perception.search import BallInView, PairOfFlight


@pytest.fixture
def ca(cfg) -> Camera:
    return Camera.of("ca", cfg.cameras["ca"], config_dir())


def test_the_guide_moves_the_ball_on_at_its_velocity_and_projects_it(ca):
    view = BallInView(horizon_s=0.02, margin_px=40)
    view.seen(1.000, np.array([0.3, 0.0, 0.4]))
    view.seen(1.005, np.array([0.3, -0.02, 0.4]))  # -4 m/s along y
    searched, px = view.pixel(ca, 1.010)
    assert searched and px == pytest.approx(ca.project(np.array([0.3, -0.04, 0.4]))[0], abs=1e-6)


def test_no_guide_before_a_ball_or_after_the_horizon_means_a_full_search(ca):
    view = BallInView(horizon_s=0.02, margin_px=40)
    assert view.pixel(ca, 1.0) == (True, None)
    view.seen(1.0, np.array([0.3, 0.0, 0.4]))
    assert view.pixel(ca, 1.021) == (True, None)
    assert view.pixel(ca, 0.99) == (True, None)  # an older frame than the guide


@pytest.mark.parametrize("p", [(0.3, -1.8, 0.2), (-2.5, -3.5, 2.0)], ids=["off the frame", "behind the camera"])
def test_a_ball_out_of_the_cameras_view_is_not_searched(ca, p):
    view = BallInView(horizon_s=0.02, margin_px=40)
    view.seen(1.0, np.array(p))
    assert view.pixel(ca, 1.0) == (False, None)


def test_the_pair_of_the_balls_heading_is_read_first_and_a_lost_ball_is_taken_as_incoming():
    pair = PairOfFlight(("ca", "cb", "cc", "cd"), ("ca", "cb"), ("cc", "cd"))
    assert pair.first() == ("ca", "cb") and pair.others() == ("cc", "cd")  # before any ball: incoming
    pair.heading(6.0)  # the robot's return flies away
    assert pair.first() == ("cc", "cd") and pair.others() == ("ca", "cb")
    pair.heading(-0.3)  # too slow along the table to say: the heading is kept
    assert pair.first() == ("cc", "cd")
    pair.heading(-4.0)  # the opponent's return
    assert pair.first() == ("ca", "cb")
    pair.heading(5.0)
    pair.lost()
    assert pair.first() == ("ca", "cb")


def test_an_empty_pair_is_every_camera():
    pair = PairOfFlight(("ca", "cb", "cc", "cd"), (), ("cc", "cd"))
    assert pair.first() == ("ca", "cb", "cc", "cd") and pair.others() == ()
    pair.heading(5.0)
    assert pair.first() == ("cc", "cd")
