"""The capture's machine-vision cameras as one rig: triggered together, their frames grouped into
one set per trigger, their faults counted, a removed camera reopened when it is back.

Each `step(now)` (the capture calls it at the trigger rate):
1. every open camera's waiting frames are taken (`PylonCamera.poll`); each camera is asked every
   `removal_check_s` whether it was removed (pylon's IsCameraDeviceRemoved costs about 1 ms a
   call, too much for every camera at every trigger, and a removed camera may go on handing over
   frames it had), and a removed one is closed and marked absent, so sets complete without it;
2. each frame gets its trigger and its exposure time on the host clock:
   - software trigger: the camera answers every trigger it was sent (one it was not ready for is
     not sent: a missed trigger, counted), so its BlockID, counted from its first frame since it
     was opened, indexes the triggers sent to it; the exposure starts at the trigger's send time
     (the emulator and cameras without a clock report timestamp 0; the spread of the receipt
     delay is measured by `ReceiptClock`);
   - hardware trigger or free run: the camera's own timestamp mapped to the host clock by the
     robust offset-and-drift fit of `CameraClock`, or the receipt time where the camera has no
     clock (nothing tells the host when such an exposure began);
3. frames go into `FrameSets`; complete sets, and incomplete ones past the timeout, come out;
4. absent cameras are tried again every `reopen_period_s`.
With a software trigger, the step begins by sending the next trigger to every open camera.
A failed buffer (`ForceFailedBuffer` on the emulator, a lost packet on GigE) is counted and leaves
its set incomplete. Counters: see `counters`.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass

from ttbot.errors import DeviceError
from ttbot.perception.camera import CameraConfig
from ttbot.perception.camera_clock import CameraClock, ClockConfig, ReceiptClock
from ttbot.perception.frame_sets import Frame, FrameSet, FrameSets
from ttbot.perception.pylon import TICKS_PER_S, Grabbed, PylonCamera
from ttbot.schema import param

SENT_KEPT = 512  # triggers remembered per camera to index its frames by (seconds of them at 200 Hz)


@dataclass(frozen=True)
class RigConfig:
    """How the capture runs its machine-vision cameras (the [capture.rig] table)."""

    set_timeout_s: float = param(0.04, gt=0.0, le=1.0)  # a trigger's set waits this long for its frames [s]
    # the emulator only: its cameras show the physics stub's ball (app/perception/playback.py)
    play_sim: bool = False
    # steps per trigger period: frames come out this much sooner after they arrive (the software
    # trigger goes out at every polls_per_trigger-th step)
    polls_per_trigger: int = param(1, ge=1, le=10)
    tolerance_share: float = param(0.4, gt=0.0, lt=0.5)  # frames of one set lie within this share of a period
    reopen_period_s: float = param(0.5, gt=0.0, le=60.0)  # a removed or missing camera is tried again this often [s]
    removal_check_s: float = param(0.05, gt=0.0, le=1.0)  # each camera is asked this often whether it was removed [s]


@dataclass
class _Member:
    """One camera of the rig and what the rig keeps of it."""

    camera: PylonCamera
    clock: CameraClock
    receipt: ReceiptClock
    sent: deque[int]  # trigger ids sent since it was opened, oldest first
    first_sent: int = 0  # how many of its sends deque has dropped
    first_block: int | None = None  # its first frame's BlockID since it was opened
    next_try_s: float = 0.0  # when an absent camera is tried again [s]
    checked_s: float = float("-inf")  # when it was last asked whether it was removed [s]
    problem: str = ""  # why it is absent


class CameraRig:
    """The rig's state: its cameras, the frame sets, the trigger counter, the counts."""

    def __init__(self, cameras: dict[str, CameraConfig], cfg: RigConfig) -> None:
        self.cfg = cfg
        self.members = {
            n: _Member(PylonCamera(n, c), CameraClock(ClockConfig()), ReceiptClock(), deque(maxlen=SENT_KEPT))
            for n, c in cameras.items()
        }
        triggers = {c.device.trigger for c in cameras.values()}
        if len(triggers) != 1:
            raise DeviceError(f"capture: the pylon cameras must share one trigger, not {', '.join(sorted(triggers))}")
        self.software = triggers == {"software"}
        period = 1.0 / max(c.fps for c in cameras.values())
        self.period_s = period
        self.sets = FrameSets(
            tuple(cameras), period, cfg.tolerance_share * period, cfg.set_timeout_s, software_trigger=self.software
        )
        self.counts: Counter[str] = Counter()
        self.next_trigger = 0
        self._sent_at: dict[int, float] = {}  # trigger id -> its send time [s], the latest SENT_KEPT
        self._before: Callable[[str, int], None] | None = None
        self.steps = 0

    def start(self, now: float) -> list[str]:
        """Open every camera; the problems of those that would not open (they are tried again)."""
        problems = []
        for name, m in self.members.items():
            if not self._open(name, m, now):
                problems.append(m.problem)
        return problems

    def _open(self, name: str, m: _Member, now: float) -> bool:
        try:
            m.camera.open()
        except DeviceError as err:
            m.problem, m.next_try_s = str(err), now + self.cfg.reopen_period_s
            self.sets.set_present(name, False)
            return False
        m.problem, m.first_block, m.first_sent = "", None, 0
        m.sent.clear()
        self.sets.set_present(name, True)
        return True

    def triggered(self, name: str) -> int:
        """Triggers camera `name` took since it was opened: the index of the frame its next one makes."""
        m = self.members[name]
        return m.first_sent + len(m.sent)

    def before_trigger(self, render: Callable[[str, int], None]) -> None:
        """Call render(camera, frame index) for every open camera before the next trigger (the
        emulator's playback of the physics stub)."""
        self._before = render

    @property
    def open_cameras(self) -> list[str]:
        return [n for n, m in self.members.items() if m.camera.is_open]

    def absent(self) -> dict[str, str]:
        """Cameras not open, with why."""
        return {n: m.problem for n, m in self.members.items() if not m.camera.is_open}

    @property
    def step_period_s(self) -> float:
        """How often `step` is due [s]."""
        return self.period_s / self.cfg.polls_per_trigger

    def step(self, now: float) -> tuple[list[FrameSet], list[FrameSet]]:
        """One step at host time now [s]: (complete sets, incomplete sets past the timeout).
        The trigger goes out first, at the period's start: a camera is ready for it once the frame
        of the last one is out (the emulator: 12 ms after its trigger), and `now` is its time."""
        if self.software and self.steps % self.cfg.polls_per_trigger == 0:
            self._trigger(now)
        self.steps += 1
        complete: list[FrameSet] = []
        for name, m in self.members.items():
            if not m.camera.is_open:
                if now >= m.next_try_s and self._open(name, m, now):
                    self.counts["reopened"] += 1
                continue
            grabbed = m.camera.poll(now)
            if self._removed(name, m, now):
                complete += self.sets.set_present(name, False)
                continue
            complete += [s for g in grabbed for s in self._take(name, m, g, now)]
        return complete, self.sets.expire(now)

    def _removed(self, name: str, m: _Member, now: float) -> bool:
        """Ask the camera, if it is due, whether it was removed; close a removed one."""
        if now - m.checked_s < self.cfg.removal_check_s:
            return False
        m.checked_s = now
        if not m.camera.removed():
            return False
        m.camera.close()
        m.problem, m.next_try_s = f"camera {name}: removed", now + self.cfg.reopen_period_s
        self.counts["removed"] += 1
        return True

    def _take(self, name: str, m: _Member, g: Grabbed, now: float) -> list[FrameSet]:
        self.counts[f"frames:{name}"] += 1
        if m.first_block is None:
            m.first_block = g.frame_id
        trigger_id, t_exposure = self._exposure(m, g)
        if g.image is None:
            self.counts[f"failed:{name}"] += 1
            return []
        if t_exposure is None:
            self.counts[f"unmatched:{name}"] += 1
            return []
        frame = Frame(name, g.frame_id, t_exposure, g.t_received_s, g.image, trigger_id)
        return self.sets.add(frame, now)

    def _exposure(self, m: _Member, g: Grabbed) -> tuple[int | None, float | None]:
        """The frame's trigger (software) and its exposure's host time [s], or None if unknown."""
        if self.software:
            index = g.frame_id - (m.first_block or 0) - m.first_sent
            if not 0 <= index < len(m.sent):
                return None, None
            trigger_id = m.sent[index]
            t_trigger = self._sent_at.get(trigger_id)
            if t_trigger is None:
                return trigger_id, None
            m.receipt.observe(t_trigger, g.t_received_s)
            return trigger_id, t_trigger
        if g.t_camera_ticks:
            t_camera = g.t_camera_ticks / TICKS_PER_S
            m.clock.observe(t_camera, g.t_received_s)
            return None, m.clock.to_host(t_camera)
        return None, g.t_received_s  # no clock and no trigger time: the receipt is all the host knows

    def _trigger(self, now: float) -> None:
        if self._sent_at and now - self._sent_at[self.next_trigger - 1] < 2.0 * self.sets.tolerance_s:
            self.counts["triggers_early"] += 1  # a late step right before its next: one frame may fit both
            return
        trigger_id = self.next_trigger
        self.next_trigger += 1
        self.sets.trigger(trigger_id, now)
        self._sent_at[trigger_id] = now
        while len(self._sent_at) > SENT_KEPT:
            del self._sent_at[next(iter(self._sent_at))]
        for name, m in self.members.items():
            if not m.camera.is_open:
                continue
            if self._before is not None:
                self._before(name, self.triggered(name))
            if m.camera.trigger():
                if len(m.sent) == m.sent.maxlen:
                    m.first_sent += 1
                m.sent.append(trigger_id)
            else:
                self.counts[f"missed_triggers:{name}"] += 1

    def counters(self) -> dict[str, int]:
        """Per camera and for the rig: frames, failed buffers, missed triggers, unmatched frames,
        removals and reopenings, sets complete and incomplete, frames the sets refused by reason."""
        sets = {k.replace(":", "_"): v for k, v in self.sets.counts.items() if not k.startswith("delivered")}
        return {
            **{k.replace(":", "_"): v for k, v in self.counts.items()},
            **{f"sets_{k}": v for k, v in sets.items()},
            "cameras_open": len(self.open_cameras),
        }

    def close(self) -> None:
        for m in self.members.values():
            m.camera.close()
