"""Grouping the frames of four cameras at 200 Hz into one set per trigger, by exposure time: a camera
started late, a missed trigger, late frames, a camera removed and back, a flood of garbage."""

from __future__ import annotations

import gc
import math

import numpy as np
import pytest

from ttbot.errors import SchemaError
from ttbot.perception.frame_sets import Frame, FrameSet, FrameSets

CAMERAS = ("c0", "c1", "c2", "c3")
PERIOD_S, TOLERANCE_S, TIMEOUT_S = 0.005, 0.001, 0.02
T0_S = 5000.0
MODES = pytest.mark.parametrize("software", [True, False], ids=["software trigger", "hardware trigger"])


def capture(n_triggers: int, seed: int = 0, start_s=None, skip=(), software: bool = True, named: bool = False):
    """The host's events in the order it sees them: ("trigger", id, t) and ("frame", Frame). The image
    of a frame is the trigger it truly answers. A camera begins at start_s[camera] after the first
    trigger and misses the triggers in skip (camera, trigger); receipts follow exposures by 1 ms plus
    an exponential 1 ms. named: frames carry the trigger_id a capture counting frames would give."""
    rng = np.random.default_rng(seed)
    start_s = start_s or {}
    events, counted = [], dict.fromkeys(CAMERAS, 0)
    for k in range(n_triggers):
        t_trigger = T0_S + k * PERIOD_S + (rng.normal(0.0, 50e-6) if software else 0.0)  # a host timer's jitter
        events.append((t_trigger, 0, ("trigger", k, t_trigger)))
        for camera in CAMERAS:
            if t_trigger < T0_S + start_s.get(camera, 0.0) or (camera, k) in skip:
                continue
            t_exposure = t_trigger + 100e-6 + rng.normal(0.0, 20e-6)  # trigger latency, clock map error
            t_received = t_exposure + 0.001 + rng.exponential(0.001)
            trigger_id = counted[camera] if named else None
            counted[camera] += 1
            events.append((t_received, 1, ("frame", Frame(camera, k, t_exposure, t_received, k, trigger_id))))
    events.sort(key=lambda e: e[:2])
    return [e[2] for e in events]


def play(fs: FrameSets, events, software: bool = True) -> list[FrameSet]:
    """Feed the events (expire at every trigger); every set that closed, the rest flushed at the end."""
    sets: list[FrameSet] = []
    for event in events:
        if event[0] == "trigger":
            if software:
                fs.trigger(event[1], event[2])
            sets += fs.expire(event[2])
        else:
            sets += fs.add(event[1], event[1].t_received_s)
    return sets + fs.expire(event_end(events))


def event_end(events) -> float:
    """A time after every set of the events expired [s]."""
    last = max(e[2] if e[0] == "trigger" else e[1].t_received_s for e in events)
    return last + 10.0 * TIMEOUT_S


def frame_sets(software: bool) -> FrameSets:
    return FrameSets(CAMERAS, PERIOD_S, TOLERANCE_S, TIMEOUT_S, software_trigger=software)


def assert_grouped_right(sets: list[FrameSet]) -> None:
    """Every set holds frames of one trigger only, within the tolerance of each other."""
    for s in sets:
        truths = {f.image for f in s.frames.values()}
        assert len(truths) <= 1
        times = [f.t_exposure_s for f in s.frames.values()]
        assert not times or max(times) - min(times) <= TOLERANCE_S
        assert s.missing == tuple(c for c in CAMERAS if c not in s.frames)


def by_trigger(sets: list[FrameSet]) -> dict[int, FrameSet]:
    return {next(iter(s.frames.values())).image: s for s in sets if s.frames}


@MODES
def test_four_cameras_at_200_hz_with_random_receipt_delays_give_one_complete_set_per_trigger(software):
    fs = frame_sets(software)
    sets = play(fs, capture(400, software=software), software)
    assert_grouped_right(sets)
    assert len(sets) == 400 and all(s.complete for s in sets)
    assert fs.counts["complete"] == 400 and fs.counts["delivered:c3"] == 400 and fs.counts["incomplete"] == 0
    assert all(abs(s.t_s - (T0_S + k * PERIOD_S)) < 0.5e-3 for k, s in by_trigger(sets).items())


@MODES
def test_a_camera_started_37_ms_late_joins_the_sets_of_the_triggers_it_answers(software):
    fs = frame_sets(software)
    sets = play(fs, capture(100, start_s={"c3": 0.037}, software=software), software)
    assert_grouped_right(sets)
    grouped = by_trigger(sets)
    assert all(not grouped[k].complete and grouped[k].missing == ("c3",) for k in range(8))  # 0..35 ms: c3 not on
    assert all(grouped[k].complete for k in range(8, 100))
    assert fs.counts["missing:c3"] == 8 and fs.counts["unmatched"] == 0


@MODES
def test_a_missed_trigger_leaves_its_set_without_that_camera_and_the_next_frame_in_the_next_set(software):
    fs = frame_sets(software)
    sets = play(fs, capture(100, skip={("c1", 50)}, software=software), software)
    assert_grouped_right(sets)
    grouped = by_trigger(sets)
    assert not grouped[50].complete and grouped[50].missing == ("c1",)
    assert grouped[51].complete and grouped[51].frames["c1"].image == 51
    assert fs.counts["incomplete"] == 1 and fs.counts["missing:c1"] == 1


def test_frames_named_by_counting_after_a_missed_trigger_are_unmatched_not_put_in_a_wrong_set():
    fs = frame_sets(True)
    sets = play(fs, capture(100, skip={("c1", 50)}, named=True))
    assert_grouped_right(sets)  # c1 names trigger k - 1 for the frame of trigger k after the miss
    assert fs.counts["unmatched"] == 49
    assert all(s.missing == ("c1",) for s in sets if s.set_id >= 50)


@MODES
def test_frames_for_a_set_already_closed_and_frames_older_than_the_timeout_are_counted_late(software):
    fs = frame_sets(software)
    if software:
        fs.trigger(0, T0_S)
    first = [Frame(c, 0, T0_S + 1e-4, T0_S + 0.002, 0) for c in CAMERAS]
    assert [s.complete for f in first for s in fs.add(f, T0_S + 0.002)] == [True]
    assert fs.add(first[0], T0_S + 0.003) == []  # its set is complete: closed
    base = T0_S + PERIOD_S
    if software:
        fs.trigger(1, base)
    for c in CAMERAS[:3]:
        assert fs.add(Frame(c, 1, base + 1e-4, base + 0.002, 1), base + 0.002) == []
    now = base + 1e-4 + TIMEOUT_S + 2e-5
    (expired,) = fs.expire(now)
    assert not expired.complete and expired.missing == ("c3",)
    assert fs.add(Frame("c3", 1, base + 1.5e-4, now, 1), now) == []  # its set expired: closed
    too_old = Frame("c0", 2, T0_S + 0.5, T0_S + 0.502, 2)
    assert fs.add(too_old, T0_S + 0.5 + TIMEOUT_S + 1e-3) == []  # exposed longer than the timeout ago, no set
    assert fs.counts["late"] == 3 and fs.counts["complete"] == 1 and fs.counts["incomplete"] == 1


@MODES
def test_a_removed_camera_is_not_waited_for_and_listed_missing_until_it_is_back(software):
    fs = frame_sets(software)
    events = capture(60, skip={("c2", k) for k in range(20, 40)}, software=software)
    sets: list[FrameSet] = []
    for event in events:
        if event[0] == "trigger":
            if event[1] == 23:
                sets += fs.set_present("c2", False)  # noticed 3 triggers after it stopped
            if event[1] == 40:
                fs.set_present("c2", True)
            if software:
                fs.trigger(event[1], event[2])
            sets += fs.expire(event[2])
        else:
            sets += fs.add(event[1], event[1].t_received_s)
    sets += fs.expire(event_end(events))
    assert_grouped_right(sets)
    grouped = by_trigger(sets)
    assert len(grouped) == 60 and all(s.complete for s in sets)
    assert all(grouped[k].missing == ("c2",) for k in range(20, 40))
    assert all(grouped[k].missing == () for k in [*range(20), *range(40, 60)])
    assert fs.counts["missing:c2"] == 0


def test_a_hundred_thousand_garbage_frames_are_counted_drops_and_the_state_stays_bounded():
    rng = np.random.default_rng(8)
    fs = frame_sets(True)
    names = [*CAMERAS, "cx", "", 7, None]
    n, closed, now = 100_000, 0, T0_S
    for i in range(n):
        if i % 100 == 0:
            now += PERIOD_S
            fs.trigger(i // 100, now)
            closed += checked(fs.expire(now))
        t = [math.nan, math.inf, -math.inf, now + 10.0, now - 10.0, now - rng.uniform(0.0, 0.03), "x"][rng.integers(7)]
        trigger_id = [None, None, 3.5, "a", int(rng.integers(-5, 2000))][rng.integers(5)]
        frame = Frame(names[rng.integers(len(names))], i, t, now, None, trigger_id) if i % 1000 else "not a frame"
        closed += checked(fs.add(frame, now))
    del frame
    gc.collect()
    held = sum(type(o) is Frame for o in gc.get_objects())
    assert held <= 2 * fs.capacity * len(CAMERAS)  # the open sets' and the expired ones' frames at most
    drops = ["malformed", "unknown_camera", "bad_time", "late", "unmatched", "duplicate"]
    delivered = sum(fs.counts[f"delivered:{c}"] for c in CAMERAS)
    assert sum(fs.counts[r] for r in drops) + delivered == n
    assert all(fs.counts[r] for r in drops) and closed
    assert len(fs.counts) <= len(drops) + 2 * len(CAMERAS) + 4  # + complete, incomplete, bad_trigger, unclaimed


def checked(sets: list[FrameSet]) -> int:
    assert_grouped_right(sets)
    return len(sets)


def test_bad_settings_and_calls_are_one_clear_error_each():
    with pytest.raises(SchemaError, match="tolerance_s"):
        FrameSets(CAMERAS, PERIOD_S, PERIOD_S / 2, TIMEOUT_S)
    with pytest.raises(SchemaError, match="cameras"):
        FrameSets(("c0", "c0"), PERIOD_S, TOLERANCE_S, TIMEOUT_S)
    fs = frame_sets(False)
    with pytest.raises(RuntimeError, match="hardware trigger"):
        fs.trigger(0, T0_S)
    with pytest.raises(ValueError, match="finite host time"):
        fs.expire(math.nan)
    with pytest.raises(SchemaError, match="one of c0"):
        fs.set_present("c9", False)


def test_bad_triggers_are_counted_and_not_recorded():
    fs = frame_sets(True)
    fs.trigger(0, T0_S)
    # an id used, within twice the tolerance of a trigger, ids not integers, a time not finite
    for trigger_id, t in [(0, 0.005), (1, 0.0015), (1.0, 0.005), (True, 0.005), (2, math.nan)]:
        fs.trigger(trigger_id, T0_S + t)
    assert fs.counts["bad_trigger"] == 5
    fs.trigger(1, T0_S + 0.005)
    assert fs.counts["bad_trigger"] == 5
