"""The capture on rendered frames: every trigger with the ball in view is an observation; while no
camera has the ball, the full-frame search runs on every lost_search_every-th trigger only, so a
ball that comes into view is observed at most that many triggers - 1 later."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ttbot.bus.messages import BallObservation, SimTruth
from ttbot.services.capture import CaptureNode

PERIOD = 0.005


def truth(k: int, ball: bool) -> SimTruth:
    t = 100.0 + k * PERIOD
    p = (0.3, -0.2 - 5.0 * k * PERIOD, 0.4) if ball else (0.0, 0.0, 0.0)
    return SimTruth(t=t, ball_id=7 if ball else 0, p=p, v=(0.0, -5.0, 0.0) if ball else (0.0,) * 3, w=(0.0,) * 3)


@pytest.mark.parametrize("every", [1, 2, 3])
def test_a_lost_ball_is_searched_every_nth_trigger_and_a_tracked_one_at_every_trigger(cfg, every):
    node = CaptureNode(replace(cfg, capture=replace(cfg.capture, lost_search_every=every)))
    empty = [node.on_message(truth(k, ball=False), 0.0) for k in range(12)]
    assert not any(empty)
    assert node.count["search_skipped"] == 12 - 12 // every
    assert node.count["frames"] == 4 * (12 // every)  # the searched triggers' frames, four cameras
    out = [node.on_message(truth(k, ball=True), 0.0) for k in range(12, 24)]
    first = next(i for i, o in enumerate(out) if o)
    assert first <= every - 1  # found at most every - 1 triggers late
    assert all(isinstance(o[0], BallObservation) for o in out[first:])  # then at every trigger
    assert node.count["search_skipped"] == 12 - 12 // every + first


LOW_NEAR = (0.3, -1.75, 0.2)  # [m]: seen by CC and CD only


def searching_every_second(cfg, **capture) -> CaptureNode:
    """The capture with its lost search on every second trigger (the counts of the tests below
    are for that; the search's own rate is the test above's)."""
    return CaptureNode(replace(cfg, capture=replace(cfg.capture, lost_search_every=2, **capture)))


def flight(
    node: CaptureNode, start: tuple[float, float, float], v: tuple[float, float, float], n: int, t0: float = 100.0
) -> list:
    """n triggers of a ball flying from `start` at v [m/s] from t0 [s]; each trigger's messages."""
    out = []
    for k in range(n):
        t = t0 + k * PERIOD
        p = tuple(s + vi * k * PERIOD for s, vi in zip(start, v, strict=True))
        out.append(node.on_message(SimTruth(t=t, ball_id=7, p=p, v=v, w=(0.0,) * 3), 0.0))
    return out


def test_a_camera_the_ball_is_out_of_is_not_searched_while_the_others_track_it(cfg):
    """Low over the robot's end of the table only CC/CD see the ball (CA/CB's pixels are 100 px and
    more off their frames), so CA/CB are not searched; without the view horizon (the baseline) they
    get a full-frame search at every trigger."""
    node = searching_every_second(cfg)
    out = flight(node, LOW_NEAR, (0.0, -1.0, 0.0), 20)
    assert all(out[3:])  # observed at every trigger once found
    seen = {n for o in out for m in o for n in m.cameras}
    assert seen == {"cc", "cd"}
    assert node.count["out_of_view"] == 2 * 16  # CA and CB skipped at every trigger after the first observation
    baseline = searching_every_second(cfg, view_horizon_s=0.0)
    assert [len(o) for o in flight(baseline, LOW_NEAR, (0.0, -1.0, 0.0), 20)] == [len(o) for o in out]
    assert baseline.count["out_of_view"] == 0


def test_a_camera_that_lost_the_ball_finds_it_again_where_the_others_see_it(cfg):
    node = CaptureNode(cfg)
    flight(node, (0.3, -0.6, 0.4), (0.0, -2.0, 0.0), 6)
    node.pixels["ca"].seen(None)  # CA lost the ball (a missed frame, say)
    guided, where = node.in_view.pixel(node.cameras["ca"], 100.0 + 6 * PERIOD)
    assert guided and where is not None
    out = flight(node, (0.3, -0.6 - 6 * 2.0 * PERIOD, 0.4), (0.0, -2.0, 0.0), 1)
    assert out[0] and "ca" in out[0][0].cameras  # found in the window where the ball was expected
    assert node.pixels["ca"].last is not None


def rendered_by_camera(node: CaptureNode) -> dict[str, int]:
    """Count each synthetic camera's renderings from now on."""
    counts = dict.fromkeys(node.sources, 0)
    for name, source in node.sources.items():

        def show(*args, name=name, show=source.show):
            counts[name] += 1
            return show(*args)

        source.show = show
    return counts


@pytest.mark.parametrize(
    ("start", "v", "pair", "renders"),
    [
        ((0.3, 0.8, 0.5), (0.0, -5.0, 0.0), ("ca", "cb"), {"ca": 13, "cb": 13, "cc": 1, "cd": 1}),
        ((0.3, -0.9, 0.4), (0.0, 5.0, 0.0), ("cc", "cd"), {"ca": 2, "cb": 2, "cc": 12, "cd": 12}),
    ],
    ids=["incoming", "return"],
)
def test_a_tracked_ball_is_read_and_rendered_by_the_pair_of_its_heading_only(cfg, start, v, pair, renders):
    """The lost search (every camera) finds the ball at the second trigger; the next reads the
    incoming pair (no heading yet: taken as incoming), and from then on its heading's pair only."""
    node = searching_every_second(cfg)
    rendered = rendered_by_camera(node)
    out = flight(node, start, v, 14)
    assert not out[0] and all(out[1:])
    assert set(out[1][0].cameras) == {"ca", "cb", "cc", "cd"}
    assert out[2][0].cameras == ("ca", "cb")
    assert all(o[0].cameras == pair for o in out[3:])
    assert rendered == renders  # a camera not read renders nothing
    assert node.count["pair_fallbacks"] == 0
    every = searching_every_second(cfg, incoming_cameras=(), return_cameras=())
    assert all(set(o[0].cameras) == {"ca", "cb", "cc", "cd"} for o in flight(every, start, v, 14)[1:])


def test_a_pair_that_loses_the_ball_is_helped_by_the_others_in_the_same_trigger(cfg):
    node = CaptureNode(cfg)
    flight(node, (0.3, 0.8, 0.5), (0.0, -5.0, 0.0), 8)
    assert node.pair.first() == ("ca", "cb")
    node.sources["cb"].show = lambda t, p, v, show=node.sources["cb"].show: show(t, np.array([0.0, 0.0, -10.0]), v)
    out = flight(node, (0.3, 0.8 - 8 * 5.0 * PERIOD, 0.5), (0.0, -5.0, 0.0), 4, 100.0 + 8 * PERIOD)  # CB: no ball
    assert all(o and set(o[0].cameras) == {"ca", "cc", "cd"} for o in out)
    assert node.count["pair_fallbacks"] == 4
