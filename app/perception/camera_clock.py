"""A camera's clock mapped to the host clock, for the exposure time of every frame.

A camera stamps each exposure with its own clock (ticks / tick rate = t_camera [s]); the host
knows a time that follows the exposure by a positive, variable delay (the frame's receipt:
readout, transfer, driver, scheduling) or precedes it (the software trigger's send time). The
two clocks differ by an offset and a drift (about 75 us/s measured), so
    t_host = a + (1 + d) t_camera + delay,  delay >= delay_min
for receipts (delay <= -delay_min for trigger send times). The delays are one-sided and heavy
tailed (a loaded host adds milliseconds at random), so a least-squares line would follow their
mean, which moves with the load; the exposure line is the lower envelope of the points.

Method (Moon, Skelly & Towsley 1999, "Estimation and removal of clock skew from network delay
measurements", the linear-programming estimate; Paxson 1998's convex-hull view of it): with
y = t_host - t_camera (negated for trigger send times, so the envelope is always below), find
the line y = alpha + beta x under every point of a sliding window that minimises the summed
distance to them: the maximum-likelihood line for exponential delays. It is the edge of the
points' lower convex hull above their mean camera time. A delay spike is above the hull and
never moves it; the line is below every point of the window, so no exposure it maps lands after
its frame's receipt (a one-time offset does, once the drift has moved the clocks apart). The
slope is held within +-drift_max: from a few pairs spanning a few milliseconds the hull's
slope is noise, and no two crystals differ by more. The hull is kept incrementally (Andrew's
monotone chain: a new point pops the vertices it hides; when the oldest point leaves, only the
points up to the next vertex are looked at again): a few microseconds a pair.

What it reaches (tests/perception/test_camera_clock.py's camera: receipts 0.5 ms exponential,
1 % of them 20 ms late, 100 cameras): after 2 s at 200 Hz the exposure within 2 us in the
median (worst 25 us) and the drift within 2.2 us/s (90 %: 6.8, worst 22: the least delays of
400 pairs are all the drift is known from); over the full 5 s window within 0.4 us/s (worst 3.9).
Receipts alone cannot tell the least delay (readout, transfer) from the offset: delay_min_s,
when known, is taken off. A host clock stepped back by less than jump_s is believed (no delay
is negative) until the window has moved past it.

A camera reopened restarts its clock (its BlockID too): its points fall far from the line. A
residual beyond `jump_s`, or a camera time not after the last, for `jump_count` pairs in a row
starts the fit again from those pairs (counted in `resets`); a single odd pair is a counted drop.

`ReceiptClock` serves a camera without a clock (pylon's emulator reports 0): the exposure is the
receipt less the median delay measured from the software trigger's send time to the receipt,
within the spread of that delay (the trigger's own latency to the exposure is not seen).
"""

from __future__ import annotations

import bisect
import itertools
import math
import numbers
import statistics
from collections import Counter, deque
from dataclasses import dataclass
from typing import Literal

from ttbot.errors import SchemaError
from ttbot.schema import param


@dataclass(frozen=True)
class ClockConfig:
    """The camera-to-host clock map of one camera."""

    # the host time observe() is given: the frame's receipt (after the exposure) or its software trigger's send (before)
    reference: Literal["receipt", "trigger"] = "receipt"
    # the window: the drift's error falls as (delay jitter) / (pairs x span); 5 s at 200 Hz keeps it under 5 us/s
    window: int = param(1000, ge=3, le=100_000)  # pairs the fit keeps at most
    window_s: float = param(5.0, gt=0.0, le=3600.0)  # and only those this close to the newest, camera time [s]
    min_points: int = param(20, ge=2, le=100_000)  # pairs in the window before the map is ready
    drift_max: float = param(200e-6, ge=0.0, le=0.01)  # the most the clocks' rates differ [s/s] (crystals: 50 ppm each)
    jump_s: float = param(0.05, gt=0.0, le=3600.0)  # a residual beyond this is a clock step, not a delay [s]
    jump_count: int = param(5, ge=1, le=1000)  # that many in a row: the camera clock restarted, the fit starts again
    # the least delay between exposure and reference, which the envelope includes and pairs alone cannot tell from the
    # offset (receipts: readout + transfer of the smallest frame; triggers: the trigger latency) [s]
    delay_min_s: float = param(0.0, ge=0.0, le=1.0)

    def __post_init__(self) -> None:
        if self.min_points > self.window:
            raise SchemaError("min_points", f"at most window ({self.window})", self.min_points)


class CameraClock:
    """The online map of one camera's clock to the host clock (state: the window of pairs).

    Feed `observe(t_camera_s, t_host_s)` with every frame's pair, in the camera's order; then
    `to_host(t_camera_s)` is the frame's exposure on the host clock. `ready` says the map holds
    (enough pairs, the last one agreed with it); `spread_s` is the median distance of the pairs
    above the line (the typical delay beyond the least); `drift` the rate difference [s/s].
    `counts` has "used" and the drops by reason: not_finite, no_timestamp (camera time 0),
    backwards, jump (beyond jump_s; the pairs of a streak that restarted the fit are then used
    too); `resets` counts the restarts."""

    def __init__(self, cfg: ClockConfig | None = None) -> None:
        self.cfg = cfg or ClockConfig()
        # y = sign (t_host - t_camera) lies above the exposure's line: +1 for receipts, -1 for trigger sends
        self._sign = 1.0 if self.cfg.reference == "receipt" else -1.0
        self.counts: Counter[str] = Counter()
        self.resets = 0
        self._hull = _LowerHull()
        self._streak: list[tuple[float, float]] = []  # the pairs in a row that disagree with the fit
        self._origin = (0.0, 0.0)  # (t_camera, t_host) [s] of the fit's first pair: x and y are relative to it
        self._last_camera_s = -math.inf

    def observe(self, t_camera_s: float, t_host_s: float) -> bool:
        """Add one frame's pair: its camera time [s] and its host reference [s] (cfg.reference).
        True if the fit took it; False for a counted drop (the reason in `counts`)."""
        if not (is_finite_time(t_camera_s) and is_finite_time(t_host_s)):
            self.counts["not_finite"] += 1
            return False
        c, h = float(t_camera_s), float(t_host_s)
        if c == 0.0:
            self.counts["no_timestamp"] += 1  # the camera has no clock: a ReceiptClock's job
            return False
        if self._hull.points:
            if c <= self._last_camera_s:
                return self._disagrees(c, h, "backwards")
            x, y = self._xy(c, h)
            alpha, beta = self._hull.line(self.cfg.drift_max)
            if abs(y - (alpha + beta * x)) > self.cfg.jump_s:
                return self._disagrees(c, h, "jump")
        self._streak.clear()
        self._take(c, h)
        return True

    def to_host(self, t_camera_s: float) -> float:
        """The exposure at camera time t_camera_s [s] on the host clock [s] (NaN in, NaN out)."""
        if not self._hull.points:
            raise RuntimeError("camera clock: no pair observed since the last reset (see ready)")
        x = t_camera_s - self._origin[0]
        alpha, beta = self._hull.line(self.cfg.drift_max)
        # t_exposure = t_host0 + x + sign (alpha + beta x) - sign delay_min
        return self._origin[1] + x + self._sign * (alpha + beta * x - self.cfg.delay_min_s)

    @property
    def ready(self) -> bool:
        """Enough pairs in the window, and the last pair agreed with the fit."""
        return len(self._hull.points) >= self.cfg.min_points and not self._streak

    @property
    def drift(self) -> float:
        """d of t_host = a + (1 + d) t_camera [s/s] (0 before two pairs)."""
        return self._sign * self._hull.line(self.cfg.drift_max)[1] if self._hull.points else 0.0

    @property
    def spread_s(self) -> float:
        """The median distance of the window's pairs above the line [s] (inf before any pair)."""
        if not self._hull.points:
            return math.inf
        alpha, beta = self._hull.line(self.cfg.drift_max)
        return statistics.median(y - (alpha + beta * x) for x, y in self._hull.points)

    def _xy(self, c: float, h: float) -> tuple[float, float]:
        x = c - self._origin[0]
        return x, self._sign * (h - self._origin[1] - x)

    def _take(self, c: float, h: float) -> None:
        if not self._hull.points:
            self._origin = (c, h)
        x, y = self._xy(c, h)
        hull = self._hull
        hull.push(x, y)
        self._last_camera_s = c
        while len(hull.points) > self.cfg.window or x - hull.points[0][0] > self.cfg.window_s:
            hull.pop_left()
        self.counts["used"] += 1

    def _disagrees(self, c: float, h: float, reason: str) -> bool:
        """A pair off the fit: dropped, unless it is the jump_count-th in a row: then the fit starts
        again from the pairs of the streak (those in camera-time order)."""
        self.counts[reason] += 1
        self._streak.append((c, h))
        if len(self._streak) < self.cfg.jump_count:
            return False
        streak, self._streak = self._streak, []
        self.resets += 1
        self._hull = _LowerHull()
        self._last_camera_s = -math.inf
        for sc, sh in streak:
            if sc > self._last_camera_s:
                self._take(sc, sh)
        return True


class _LowerHull:
    """The lower convex hull of points with increasing x, over a window dropped from the left."""

    def __init__(self) -> None:
        self.points: deque[tuple[float, float]] = deque()  # the window, x increasing
        self._hull: deque[tuple[float, float]] = deque()  # its lower hull's vertices; the first is the first point
        self._sum_x = 0.0
        self._line: tuple[float, float] | None = None  # (alpha, beta), cached until the window changes

    def push(self, x: float, y: float) -> None:
        p = (x, y)
        hull = self._hull
        while len(hull) >= 2 and _cross(hull[-2], hull[-1], p) < 0.0:
            hull.pop()  # hull[-1] is above the chord from hull[-2] to p
        hull.append(p)
        self.points.append(p)
        self._sum_x += x
        self._line = None

    def pop_left(self) -> None:
        old = self.points.popleft()
        self._sum_x -= old[0]
        self._line = None
        hull = self._hull
        hull.popleft()
        if not hull:
            self._sum_x = 0.0
            return
        # points between the old first vertex and the next may be on the hull now: rebuild that stretch
        chain: list[tuple[float, float]] = []
        for q in self.points:
            while len(chain) >= 2 and _cross(chain[-2], chain[-1], q) < 0.0:
                chain.pop()
            chain.append(q)
            if q is hull[0]:
                break
        chain.pop()
        hull.extendleft(reversed(chain))

    def line(self, beta_max: float) -> tuple[float, float]:
        """(alpha, beta): the line y = alpha + beta x under every point with the least summed distance
        to them, |beta| <= beta_max: the hull edge above the points' mean x, or where that edge is
        steeper, the line of slope +-beta_max through the vertex it touches."""
        if self._line is None:
            hull = self._hull
            x_mean = self._sum_x / len(self.points)
            beta = 0.0
            for a, b in itertools.pairwise(hull):
                beta = (b[1] - a[1]) / (b[0] - a[0])
                if b[0] >= x_mean:
                    break
            beta = min(max(beta, -beta_max), beta_max)
            self._line = (min(y - beta * x for x, y in hull), beta)
        return self._line


def _cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    """> 0 when o -> a -> b turns left (counter-clockwise)."""
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def is_finite_time(value: object) -> bool:
    """A time argument that can be used: a real number (numpy's included, not a bool), finite."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class ReceiptClockConfig:
    """The exposure times of a camera without a clock."""

    window: int = param(200, ge=1, le=100_000)  # measured delays kept
    min_points: int = param(20, ge=1, le=100_000)  # delays measured before the median replaces the nominal delay
    nominal_delay_s: float = param(0.0, ge=0.0, le=1.0)  # the delay from trigger to receipt assumed until measured [s]
    max_delay_s: float = param(0.1, gt=0.0, le=10.0)  # a longer one is not this trigger's frame: dropped [s]

    def __post_init__(self) -> None:
        if self.min_points > self.window:
            raise SchemaError("min_points", f"at most window ({self.window})", self.min_points)


class ReceiptClock:
    """The exposure of a camera without a clock: the receipt less the median delay (state: the
    window of delays from the software trigger's send to the receipt, both on the host clock).

    Feed `observe(t_trigger_s, t_received_s)` with the frames whose trigger is known; `to_host`
    maps any frame's receipt. Until min_points delays are measured (`ready`) the nominal delay
    is used, and `spread_s` (half the delays' interquartile range) is inf."""

    def __init__(self, cfg: ReceiptClockConfig | None = None) -> None:
        self.cfg = cfg or ReceiptClockConfig()
        self.counts: Counter[str] = Counter()
        self._delays: deque[float] = deque()  # in arrival order
        self._sorted: list[float] = []  # the same, sorted

    def observe(self, t_trigger_s: float, t_received_s: float) -> bool:
        """Add the delay of one frame from its trigger's send time [s] to its receipt [s]. True if
        taken; False for a counted drop (not finite, negative, longer than max_delay_s)."""
        if not (is_finite_time(t_trigger_s) and is_finite_time(t_received_s)):
            self.counts["not_finite"] += 1
            return False
        delay = float(t_received_s) - float(t_trigger_s)
        if delay < 0.0:
            self.counts["negative"] += 1
            return False
        if delay > self.cfg.max_delay_s:
            self.counts["too_long"] += 1
            return False
        self._delays.append(delay)
        bisect.insort(self._sorted, delay)
        if len(self._delays) > self.cfg.window:
            old = self._delays.popleft()
            del self._sorted[bisect.bisect_left(self._sorted, old)]
        self.counts["used"] += 1
        return True

    def to_host(self, t_received_s: float) -> float:
        """The exposure [s] of the frame received at t_received_s [s], on the host clock."""
        return t_received_s - self.delay_s

    @property
    def ready(self) -> bool:
        """At least min_points delays measured."""
        return len(self._sorted) >= self.cfg.min_points

    @property
    def delay_s(self) -> float:
        """The median measured delay [s] (the nominal one until ready)."""
        if not self.ready:
            return self.cfg.nominal_delay_s
        s, n = self._sorted, len(self._sorted)
        return 0.5 * (s[(n - 1) // 2] + s[n // 2])

    @property
    def spread_s(self) -> float:
        """Half the interquartile range of the measured delays [s] (inf until ready)."""
        if not self.ready:
            return math.inf
        s, n = self._sorted, len(self._sorted)
        return 0.5 * (s[(3 * n) // 4] - s[n // 4])
