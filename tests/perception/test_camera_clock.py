"""The camera clock map: a simulated camera whose clock runs 1000 s behind the host's and 75 us/s
fast, with exponential receipt delays and delay spikes; restarts, backward and non-finite times."""

from __future__ import annotations

import math
import statistics

import numpy as np
import pytest

from ttbot.errors import SchemaError
from ttbot.perception.camera_clock import CameraClock, ClockConfig, ReceiptClock, ReceiptClockConfig

RATE_HZ = 200.0
OFFSET_S, DRIFT = 1000.0, 75e-6  # t_host = OFFSET + (1 + DRIFT) t_camera


def camera(duration_s: float, seed: int, t0_s: float = 5000.0, spikes: float = 0.01):
    """(t_camera, true exposure on the host clock, receipt) per frame of a camera at 200 Hz: receipt
    delays exponential with a 0.5 ms mean, a share `spikes` of them 20 ms longer."""
    rng = np.random.default_rng(seed)
    t_exposure = t0_s + np.arange(round(duration_s * RATE_HZ)) / RATE_HZ
    delay = rng.exponential(0.5e-3, t_exposure.size) + 0.02 * (rng.random(t_exposure.size) < spikes)
    t_camera = (t_exposure - OFFSET_S) / (1.0 + DRIFT)
    return list(zip(t_camera.tolist(), t_exposure.tolist(), (t_exposure + delay).tolist(), strict=True))


def fed(frames, clock: CameraClock | None = None) -> CameraClock:
    clock = clock or CameraClock()
    for c, _, h in frames:
        clock.observe(c, h)
    return clock


def test_after_2_s_the_exposure_is_within_100_us_and_the_drift_within_5_us_per_s_in_the_median():
    # 20 cameras: from 400 pairs the drift is known to a few us/s (the tails are the delays', not the method's)
    drift_errors = []
    for seed in range(20):
        frames = camera(2.0, seed)
        clock = fed(frames)
        c, t_exposure, _ = frames[-1]
        assert clock.ready
        assert abs(clock.to_host(c) - t_exposure) < 100e-6
        drift_errors.append(abs(clock.drift - DRIFT))
    assert statistics.median(drift_errors) < 5e-6 and max(drift_errors) < 30e-6


def test_over_a_full_window_of_5_s_every_cameras_drift_is_within_5_us_per_s():
    for seed in range(20):
        clock = fed(camera(5.0, seed))
        assert abs(clock.drift - DRIFT) < 5e-6


def test_every_frame_after_the_first_second_is_mapped_within_100_us_delay_spikes_included():
    clock = CameraClock()
    for i, (c, t_exposure, h) in enumerate(camera(10.0, seed=1, spikes=0.05)):
        clock.observe(c, h)
        if i >= RATE_HZ:
            assert abs(clock.to_host(c) - t_exposure) < 100e-6
    assert clock.spread_s == pytest.approx(0.5e-3 * math.log(2.0), rel=0.2)  # the median of the delays above the least


def test_no_exposure_is_ever_mapped_after_its_receipt():
    # a one-time offset would: after 60 s the 75 us/s drift has moved the clocks 4.5 ms apart
    clock = CameraClock()
    for c, _, h in camera(60.0, seed=2):
        assert clock.observe(c, h)
        assert clock.to_host(c) <= h + 1e-9


def test_with_trigger_send_times_the_exposure_follows_the_send_and_is_within_100_us():
    rng = np.random.default_rng(3)
    clock = CameraClock(ClockConfig(reference="trigger"))
    for c, t_exposure, _ in camera(3.0, seed=3):
        t_send = t_exposure - 20e-6 - rng.exponential(50e-6)  # the trigger's latency to the exposure
        clock.observe(c, t_send)
        assert clock.to_host(c) >= t_send - 1e-9
    assert abs(clock.to_host(c) - t_exposure) < 100e-6 and abs(clock.drift - DRIFT) < 5e-6


@pytest.mark.parametrize("jump_s", [-3.0, 3.0], ids=["restarted behind", "restarted ahead"])
def test_a_camera_clock_jump_of_3_s_restarts_the_fit_within_jump_count_frames_and_it_recovers(jump_s):
    cfg = ClockConfig()
    clock = fed(camera(2.0, seed=4))
    after = [(c + jump_s, t, h) for c, t, h in camera(3.0, seed=5, t0_s=5002.0)]  # the camera reopened
    for i, (c, _, h) in enumerate(after[: cfg.jump_count]):
        clock.observe(c, h)
        assert clock.resets == (1 if i == cfg.jump_count - 1 else 0)
        assert not clock.ready
    fed(after[cfg.jump_count :], clock)
    c, t_exposure, _ = after[-1]
    assert clock.ready and clock.resets == 1
    assert abs(clock.to_host(c) - t_exposure) < 100e-6 and abs(clock.drift - DRIFT) < 5e-6


def test_a_clock_going_backwards_and_non_finite_or_missing_times_are_counted_drops():
    frames = camera(2.0, seed=6)
    clock = fed(frames)
    c, t_exposure, h = frames[-1]
    before = clock.to_host(c)
    bad = [(c - 0.5, h + 0.001), (math.nan, h), (c, math.inf), (-math.inf, h), (0.0, h), ("1.0", h), (True, h)]
    assert not any(clock.observe(*pair) for pair in bad)
    assert clock.counts["backwards"] == 1 and clock.counts["not_finite"] == 5 and clock.counts["no_timestamp"] == 1
    assert clock.to_host(c) == before and clock.resets == 0
    c_next = c + 1.0 / RATE_HZ / (1.0 + DRIFT)
    assert clock.observe(c_next, t_exposure + 1.0 / RATE_HZ + 1e-4) and clock.ready


def test_a_map_without_pairs_is_not_ready_and_says_so():
    clock = CameraClock()
    assert not clock.ready and clock.spread_s == math.inf and clock.drift == 0.0
    with pytest.raises(RuntimeError, match="no pair observed"):
        clock.to_host(1.0)


def test_a_window_smaller_than_the_pairs_it_needs_is_one_config_error():
    with pytest.raises(SchemaError, match="min_points"):
        ClockConfig(window=10, min_points=20)


def test_a_camera_without_a_clock_gets_its_receipt_less_the_median_trigger_to_receipt_delay():
    rng = np.random.default_rng(7)
    clock = ReceiptClock(ReceiptClockConfig(nominal_delay_s=0.002))
    assert not clock.ready and clock.delay_s == 0.002 and clock.spread_s == math.inf
    t_send = 100.0 + np.arange(400) / RATE_HZ
    t_received = t_send + 30e-6 + 0.002 + rng.exponential(0.5e-3, t_send.size)  # latency, transfer, host load
    for ts, tr in zip(t_send.tolist(), t_received.tolist(), strict=True):
        assert clock.observe(ts, tr)
    median = 0.00203 + 0.5e-3 * math.log(2.0)
    assert clock.ready and clock.delay_s == pytest.approx(median, abs=0.1e-3)
    assert clock.spread_s == pytest.approx(0.5 * 0.5e-3 * math.log(3.0), rel=0.3)  # half the exponential's IQR
    errors = np.abs([clock.to_host(tr) - ts for ts, tr in zip(t_send, t_received, strict=True)])
    assert np.mean(errors <= clock.spread_s) >= 0.5  # most sends within the spread of the estimate
    assert not clock.observe(math.nan, 1.0) and not clock.observe(2.0, 1.0) and not clock.observe(1.0, 2.0)
    assert clock.counts["not_finite"] == 1 and clock.counts["negative"] == 1 and clock.counts["too_long"] == 1
