"""The frames of cameras triggered together, grouped into one set per trigger by exposure time.

Why by time: a camera's frame counter (BlockID) counts the exposures it made since it was
opened, so a camera started later, a missed trigger or a failed buffer shifts it against the
other cameras' counters, and sets grouped by counter mix frames of different triggers (as
they did with four cameras not started together). A frame's exposure on the host clock
(CameraClock.to_host) says which trigger it answers whatever happened before.

Method:
- Software trigger: the capture reports each trigger it sends (`trigger(id, t)`). A frame
  belongs to the trigger whose send time is nearest its exposure, if within tolerance_s (which
  covers the trigger latency and the clock map's error, and is under half the period, so no
  frame fits two triggers). A frame naming its trigger_id must lie within the tolerance of that
  trigger's time too: a capture that names triggers by counting frames is one off after a miss.
- Hardware trigger (nothing reports the triggers, a frame's trigger_id is not looked at): the
  sets sit on a grid of the period. A frame within tolerance_s of a set joins it, one at least
  period - tolerance from every set starts a new one; one in between fits no trigger.
- Either way the frames of one set lie within tolerance_s of each other (latest - earliest).
A set is complete when every present camera delivered a frame (`add` returns it). A set older
than timeout_s (after its trigger's time, or its first exposure) is closed incomplete and handed
out by `expire`: the caller triangulates with fewer cameras or drops it (a software trigger no
camera answered gives a set without frames, timed at the trigger). A camera marked absent
(`set_present`) is not waited for; it is listed in `missing`.

Every frame not put in a set is one count in `counts`, by reason:
    malformed       not a Frame, or a trigger_id that is not an integer
    unknown_camera  a camera not among the names
    bad_time        a time not finite; an exposure after its receipt or after now (beyond the tolerance)
    absent          from a camera marked absent
    late            its set is closed, or it was exposed more than timeout_s before now
    unmatched       no trigger (or grid point) within the tolerance of its exposure, or it would
                    spread its set beyond the tolerance
    duplicate       a second frame of one camera for one set (the first is kept)
and, per set: complete, incomplete (with missing:<camera> for each camera it waited for in vain),
delivered:<camera> per frame put in a set, bad_trigger per trigger not recorded (not an integer,
not finite, an id already used, or within twice the tolerance of another trigger), unclaimed per
expired set dropped because expire() was not called for `capacity` of them.

Memory is bounded whatever comes in: at most `capacity` sets open (the oldest is closed early
beyond it) and as many expired sets held for expire(); closed sets are remembered (to tell a
late frame) for timeout_s + 2 tolerance_s and at most `capacity` of them.
"""

from __future__ import annotations

import math
import numbers
import statistics
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass

from ttbot.errors import SchemaError
from ttbot.perception.camera_clock import is_finite_time


@dataclass(frozen=True)
class Frame:
    """One delivered frame, its exposure already on the host clock."""

    camera: str  # the camera's name
    frame_id: int  # the camera's own frame counter (BlockID); not used for grouping
    t_exposure_s: float  # the exposure on the host clock [s] (CameraClock.to_host)
    t_received_s: float  # the host time it was received [s]
    image: object  # the image (an ndarray), not inspected here
    trigger_id: int | None = None  # the software trigger it answers, when the capture knows it


@dataclass(frozen=True)
class FrameSet:
    """The frames of one trigger."""

    set_id: int  # the trigger's id (software trigger), or a running number (hardware trigger)
    t_s: float  # the set's exposure time: the mean of its frames' (its trigger's time without frames) [s]
    frames: dict[str, Frame]  # camera -> its frame, in the order of the camera names
    complete: bool  # every camera present when it closed delivered
    missing: tuple[str, ...]  # the cameras without a frame in it (absent ones included)


class _Open:
    """A set still taking frames."""

    __slots__ = ("frames", "required", "set_id", "t_ref")

    def __init__(self, set_id: int, t_ref: float, required: set[str]) -> None:
        self.set_id = set_id
        self.t_ref = t_ref  # its trigger's time, or its first exposure [s]
        self.frames: dict[str, Frame] = {}
        self.required = required  # the cameras it waits for


class FrameSets:
    """Groups frames into sets, one per trigger (state: the open sets, the closed ones remembered,
    the expired ones not yet handed out, which cameras are present).

    Call `trigger` for every software trigger sent (software_trigger=True), `add` for every frame,
    `expire` regularly (every trigger period): `add` returns the sets it completed, `expire` the
    incomplete ones past the timeout. Times are host-clock seconds; `now` is the caller's clock."""

    def __init__(
        self,
        cameras: Sequence[str],
        period_s: float,
        tolerance_s: float,
        timeout_s: float,
        *,
        software_trigger: bool = False,
    ) -> None:
        names = tuple(cameras)
        if not names or len(set(names)) != len(names) or not all(isinstance(c, str) and c for c in names):
            raise SchemaError("cameras", "one or more distinct camera names", names)
        if not (is_finite_time(period_s) and period_s > 0.0):
            raise SchemaError("period_s", "a trigger period > 0 [s]", period_s)
        if not (is_finite_time(tolerance_s) and 0.0 < tolerance_s < 0.5 * period_s):
            raise SchemaError("tolerance_s", f"a tolerance in (0, half the period {0.5 * period_s:g}) [s]", tolerance_s)
        if not (is_finite_time(timeout_s) and timeout_s > 0.0):
            raise SchemaError("timeout_s", "a timeout > 0 [s]", timeout_s)
        self.cameras = names
        self.period_s, self.tolerance_s, self.timeout_s = float(period_s), float(tolerance_s), float(timeout_s)
        self.software_trigger = software_trigger
        # sets at least period - tolerance (> period / 2) apart: twice the sets a timeout holds, and slack
        self.capacity = 2 * math.ceil((self.timeout_s + 2.0 * self.tolerance_s) / self.period_s) + 2
        self.counts: Counter[str] = Counter()
        self._present = set(names)
        self._open: dict[int, _Open] = {}  # set id -> open set, in the order they were opened
        self._closed: dict[int, float] = {}  # set id -> t_ref of the sets closed lately, in closing order
        self._expired: deque[FrameSet] = deque()  # closed by the timeout, for expire()
        self._next_id = 0  # the hardware trigger's running set number

    def trigger(self, trigger_id: int, t_host_s: float) -> None:
        """Record a software trigger sent at t_host_s [s] (host clock); a bad one is counted."""
        if not self.software_trigger:
            raise RuntimeError("FrameSets.trigger: made for a hardware trigger (software_trigger=False)")
        if not (_is_id(trigger_id) and is_finite_time(t_host_s)):
            self.counts["bad_trigger"] += 1
            return
        t = float(t_host_s)
        ambiguous = self._nearest(t)[1] < 2.0 * self.tolerance_s  # a frame could fit both
        if trigger_id in self._open or trigger_id in self._closed or ambiguous:
            self.counts["bad_trigger"] += 1
            return
        if self._present:  # with no camera present nothing would come
            self._open_set(_Open(trigger_id, t, set(self._present)))

    def add(self, frame: Frame, now: float) -> list[FrameSet]:
        """Put a frame in its set at host time now [s]: the sets it completed (none or one)."""
        now = _now(now)
        self._sweep(now)
        reason = self._reject(frame, now)
        target = reason or (self._by_trigger(frame) if self.software_trigger else self._on_grid(frame))
        if isinstance(target, str):
            self.counts[target] += 1
            return []
        if frame.camera in target.frames:
            self.counts["duplicate"] += 1
            return []
        t = float(frame.t_exposure_s)
        times = [f.t_exposure_s for f in target.frames.values()]
        if times and max(*times, t) - min(*times, t) > self.tolerance_s:
            self.counts["unmatched"] += 1
            return []
        target.frames[frame.camera] = frame
        self.counts[f"delivered:{frame.camera}"] += 1
        return [self._close(target, complete=True)] if target.required <= target.frames.keys() else []

    def expire(self, now: float) -> list[FrameSet]:
        """The incomplete sets closed by the timeout up to host time now [s], oldest first."""
        self._sweep(_now(now))
        out = list(self._expired)
        self._expired.clear()
        return out

    def set_present(self, camera: str, present: bool) -> list[FrameSet]:
        """Mark a camera present (sets opened from now on wait for it) or absent (no set waits for
        it any more): the open sets that this completed."""
        if camera not in self.cameras:
            raise SchemaError("camera", f"one of {', '.join(self.cameras)}", camera)
        if present:
            self._present.add(camera)
            return []
        self._present.discard(camera)
        done = []
        for s in list(self._open.values()):
            s.required.discard(camera)
            if s.frames and s.required <= s.frames.keys():
                done.append(self._close(s, complete=True))
        return done

    def _reject(self, frame: Frame, now: float) -> str | None:
        """The reason a frame cannot go in any set, checked before looking for one."""
        if not isinstance(frame, Frame) or not (frame.trigger_id is None or _is_id(frame.trigger_id)):
            return "malformed"
        if not isinstance(frame.camera, str) or frame.camera not in self.cameras:
            return "unknown_camera"
        if not (is_finite_time(frame.t_exposure_s) and is_finite_time(frame.t_received_s)):
            return "bad_time"
        t = float(frame.t_exposure_s)
        if t > now + self.tolerance_s or t > frame.t_received_s + self.tolerance_s:
            return "bad_time"  # exposed after it was received: the clock map is broken
        if frame.camera not in self._present:
            return "absent"
        if t < now - self.timeout_s:
            return "late"
        return None

    def _by_trigger(self, frame: Frame) -> _Open | str:
        """The open set of the frame's software trigger, or why there is none."""
        t = float(frame.t_exposure_s)
        if frame.trigger_id is not None:
            s = self._open.get(frame.trigger_id)
            if s is not None:
                return s if abs(t - s.t_ref) <= self.tolerance_s else "unmatched"
            return "late" if frame.trigger_id in self._closed else "unmatched"
        nearest, dist = self._nearest(t)
        if dist > self.tolerance_s:
            return "unmatched"
        return nearest if nearest is not None else "late"

    def _on_grid(self, frame: Frame) -> _Open | str:
        """The open set of the frame's hardware trigger (a new one on the grid), or why there is none."""
        t = float(frame.t_exposure_s)
        nearest, dist = self._nearest(t)
        if dist <= self.tolerance_s:
            return nearest if nearest is not None else "late"
        if dist < self.period_s - self.tolerance_s:
            return "unmatched"  # between two grid points: no trigger there
        s = _Open(self._next_id, t, set(self._present))
        self._next_id += 1
        self._open_set(s)
        return s

    def _nearest(self, t: float) -> tuple[_Open | None, float]:
        """The set whose t_ref is nearest t: the open one (None for a closed one) and the distance [s]."""
        best: _Open | None = None
        dist = math.inf
        for s in self._open.values():
            if abs(t - s.t_ref) < dist:
                best, dist = s, abs(t - s.t_ref)
        for t_ref in self._closed.values():
            if abs(t - t_ref) < dist:
                best, dist = None, abs(t - t_ref)
        return best, dist

    def _open_set(self, s: _Open) -> None:
        if len(self._open) >= self.capacity:  # the oldest goes first
            self._expire_one(next(iter(self._open.values())))
        self._open[s.set_id] = s

    def _sweep(self, now: float) -> None:
        """Close the open sets past the timeout; forget closed sets no frame can still be for."""
        for s in [s for s in self._open.values() if s.t_ref + self.timeout_s < now]:
            self._expire_one(s)
        horizon = now - self.timeout_s - 2.0 * self.tolerance_s
        for set_id in [i for i, t_ref in self._closed.items() if t_ref < horizon]:
            del self._closed[set_id]

    def _expire_one(self, s: _Open) -> None:
        if len(self._expired) >= self.capacity:
            self._expired.popleft()
            self.counts["unclaimed"] += 1
        self._expired.append(self._close(s, complete=False))

    def _close(self, s: _Open, complete: bool) -> FrameSet:
        del self._open[s.set_id]
        self._closed[s.set_id] = s.t_ref
        if len(self._closed) > self.capacity:
            del self._closed[next(iter(self._closed))]
        self.counts["complete" if complete else "incomplete"] += 1
        for camera in s.required - s.frames.keys():
            self.counts[f"missing:{camera}"] += 1
        frames = {c: s.frames[c] for c in self.cameras if c in s.frames}
        t_s = statistics.fmean(f.t_exposure_s for f in frames.values()) if frames else s.t_ref
        return FrameSet(s.set_id, t_s, frames, complete, tuple(c for c in self.cameras if c not in frames))


def _is_id(value: object) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _now(now: float) -> float:
    if not is_finite_time(now):
        raise ValueError(f"FrameSets: now must be a finite host time [s], not {now!r}")
    return float(now)
