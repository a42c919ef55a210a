"""Which plans the fsm's strokes carried (arm.command's plan_id), for the strategy's learning and
the session summary alike: a refined plan whose stroke was not feasible left the first plan's
stroke in force, and its landing is that plan's."""

from __future__ import annotations

from collections import deque


class CarriedPlans:
    """The ids of the last few plans a stroke carried, newest last."""

    def __init__(self, keep: int) -> None:
        self.ids: deque[int] = deque(maxlen=keep)

    def planned(self, plan_id: int) -> None:
        """A plan answered: no stroke can carry it yet (a restarted fsm numbers its requests from 1
        again: an id a stroke carried before the restart is not this plan's)."""
        if plan_id in self.ids:
            self.ids.remove(plan_id)

    def carried(self, plan_id: int) -> None:
        """A stroke carrying plan plan_id (0: none, a recovery) was commanded."""
        if plan_id and plan_id not in self.ids:
            self.ids.append(plan_id)

    def refused(self, plan_id: int) -> None:
        """The arm refused the stroke of plan plan_id: the stroke in force carries an earlier plan."""
        if plan_id in self.ids:
            self.ids.remove(plan_id)

    def __contains__(self, plan_id: int) -> bool:
        return plan_id in self.ids

    def __len__(self) -> int:
        return len(self.ids)
