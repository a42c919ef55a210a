"""The chaos soak's arithmetic: what each injected fault cost, and how play went between faults.

Pure: the shell (tools/soak_cmd.py) injects the faults into a running robot on the physics stub
and notes, on one monotonic clock, when each fault was injected and when its cause ended (the
killed process running again, the stopped one continued, the latched fault reset by the
operator, the disk given its space back), and what the bus said: the robot's hits and misses
(sim.event) and the fsm's transitions (fsm.state). From those:

- per fault: seconds from the cause's end to the robot being ready to play again ("back in
  play": the fsm out of fault into waiting or tracking, or at once if it never left play), and
  to the robot's next hit (which a missed ball puts a serve's pause and flight later), the balls
  the robot missed from the injection to that hit, and the fsm's path in between;
- between faults: the hits and the misses outside every fault's window (from its injection to
  the next hit after its cause ended), which must be none;
- memory: each process's resident set at a reference time and at the end.
"""

from __future__ import annotations

from dataclasses import dataclass, field

BACK_IN_PLAY_S = 2.0  # a fault's cost target: ready to play within this of the cause's end [s]
READY = ("waiting", "tracking", "striking")  # the fsm's states of a robot in play
RSS_SHARE, RSS_SLACK_B = 0.10, 10 * 2**20  # growth allowed from the reference: 10 %, or 10 MB


@dataclass
class Fault:
    """One injected fault, on the shell's monotonic clock [s]."""

    kind: str  # "kill:NAME", "stop:NAME", "emcy", "heartbeat", "disk"
    t_inject: float
    t_cause_end: float | None = None  # None: the cause never ended (the session ended first)
    detail: str = ""  # what the operator saw (a latched fault's reason), or why it failed


@dataclass(frozen=True)
class Event:
    t: float  # when the shell received it [s], its monotonic clock
    kind: str  # "hit", "miss" (the robot's), "fsm" (a transition: detail is the new state)
    detail: str = ""


@dataclass
class FaultRow:
    kind: str
    cause_s: float | None  # from the injection to the cause's end [s]
    to_ready_s: float | None  # from the cause's end to the robot in play again [s] (None: it never was)
    to_next_hit_s: float | None  # from the cause's end to the robot's next hit [s] (None: none came)
    missed: int  # the robot's misses from the injection to that hit
    fsm_path: list[str] = field(default_factory=list)  # the fsm's states in that window, in order
    detail: str = ""

    @property
    def back_in_play(self) -> bool:
        """Ready within BACK_IN_PLAY_S, and no ball missed beyond the one in flight."""
        ready = self.to_ready_s is not None and self.to_ready_s <= BACK_IN_PLAY_S
        return ready and self.to_next_hit_s is not None and self.missed <= 1


def _ready_at(fault: Fault, inside: list[Event]) -> float | None:
    """When the robot was in play again after the fault's cause ended: the fsm's first transition
    into play after its last fault in the window, not before the cause ended; the cause's end
    itself when the fsm stayed in play."""
    faults = [k for k, e in enumerate(inside) if e.kind == "fsm" and e.detail == "fault"]
    if not faults:
        return fault.t_cause_end
    back = next((e.t for e in inside[faults[-1] :] if e.kind == "fsm" and e.detail in READY), None)
    return None if back is None else max(back, fault.t_cause_end)


def _window_end(fault: Fault, events: list[Event]) -> float | None:
    """The robot's first return after the fault's cause ended: a hit after the fsm struck again
    since its last fault (a racket's contact while the fsm recovers is no return: the stub counts
    it a hit, and the ball it sends weakly back is the fault's, not play's)."""
    if fault.t_cause_end is None:
        return None
    faulted = False  # the fsm went to fault since the injection and has not struck since
    for e in events:
        if e.t < fault.t_inject:
            continue
        if e.kind == "fsm" and e.detail in ("fault", "striking"):
            faulted = e.detail == "fault"
        elif e.kind == "hit" and e.t >= fault.t_cause_end and not faulted:
            return e.t
    return None


def fault_rows(faults: list[Fault], events: list[Event]) -> list[FaultRow]:
    """What each fault cost (events in time order)."""
    rows = []
    for f in faults:
        end = _window_end(f, events)
        until = end if end is not None else float("inf")
        inside = [e for e in events if f.t_inject <= e.t <= until]
        path = [e.detail for e in inside if e.kind == "fsm"]
        ready = None if f.t_cause_end is None else _ready_at(f, inside)
        rows.append(
            FaultRow(
                kind=f.kind,
                cause_s=None if f.t_cause_end is None else f.t_cause_end - f.t_inject,
                to_ready_s=None if ready is None else ready - f.t_cause_end,
                to_next_hit_s=None if end is None else end - f.t_cause_end,
                missed=sum(e.kind == "miss" for e in inside),
                fsm_path=[s for k, s in enumerate(path) if k == 0 or s != path[k - 1]],
                detail=f.detail,
            )
        )
    return rows


def between_faults(faults: list[Fault], events: list[Event]) -> dict[str, int]:
    """The robot's hits and misses outside every fault's window."""
    windows = [(f.t_inject, _window_end(f, events) or float("inf")) for f in faults]

    def outside(e: Event) -> bool:
        return not any(a <= e.t <= b for a, b in windows)

    return {
        "hits": sum(e.kind == "hit" and outside(e) for e in events),
        "misses": sum(e.kind == "miss" and outside(e) for e in events),
    }


def rss_growth(reference: dict[str, int], end: dict[str, int]) -> dict[str, dict[str, float | bool]]:
    """Each process's resident set [bytes] at the reference and at the end, and whether it kept
    within RSS_SHARE (or RSS_SLACK_B) of the reference."""
    out = {}
    for name in sorted(reference.keys() & end.keys()):
        a, b = reference[name], end[name]
        out[name] = {
            "reference_mb": a / 2**20,
            "end_mb": b / 2**20,
            "ok": b <= max(a * (1 + RSS_SHARE), a + RSS_SLACK_B),
        }
    return out
