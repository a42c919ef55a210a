"""Which plans the fsm's strokes carried (arm.command's plan_id, less those whose stroke the arm
refused: fsm.state's refused_plan_id), for the strategy's learning: a refined plan whose stroke
was not feasible left the first plan's stroke in force, and its landing is that plan's. (The
session summary reads the arm's answers in arm.state itself: app/record/summary.py.)"""

from __future__ import annotations

from collections import deque


class CarriedPlans:
    """The ids of the last few plans a stroke carried, newest last."""

    def __init__(self, keep: int) -> None:
        self.ids: deque[int] = deque(maxlen=keep)

    def discard(self, plan_id: int) -> None:
        """No stroke carries plan plan_id (now): it was just answered (a restarted fsm numbers its
        requests from 1 again, so an id a stroke carried before the restart is not this plan's),
        or the arm refused its stroke and an earlier plan's stays in force."""
        if plan_id in self.ids:
            self.ids.remove(plan_id)

    def carried(self, plan_id: int) -> None:
        """A stroke carrying plan plan_id (0: none, a recovery) was commanded."""
        if plan_id and plan_id not in self.ids:
            self.ids.append(plan_id)

    def __contains__(self, plan_id: int) -> bool:
        return plan_id in self.ids

    def __len__(self) -> int:
        return len(self.ids)
