"""The services by name, imported lazily (python-can's backend table): `ttbot service NAME`."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import TYPE_CHECKING

from ttbot.services.auth import OPERATOR

if TYPE_CHECKING:  # the table itself imports nothing heavy: ttbot status reads it
    from ttbot.services.runtime import Node
    from ttbot.settings import Config

SERVICES: dict[str, tuple[str, str]] = {
    "sim": ("ttbot.services.sim", "SimNode"),
    "arm": ("ttbot.services.arm", "ArmNode"),
    "capture": ("ttbot.services.capture", "CaptureNode"),
    "tracker": ("ttbot.services.tracker", "TrackerNode"),
    "strategy": ("ttbot.services.strategy", "StrategyNode"),
    "fsm": ("ttbot.services.fsm", "FsmNode"),
    "recorder": ("ttbot.services.recorder", "RecorderNode"),
    "drives": ("ttbot.services.drives", "DrivesNode"),
}
# scheduling priority (nice) of each process. The plan path (fsm and strategy engine) first: at nice
# 0 on two loaded cores a refined plan's answer (4.6 ms of work) waits for the CPU, p50 11 ms and up
# to 26 ms, late enough now and then to reach the stroke's freeze, so the stroke plays the first
# plan's racket (15-30 cm off); at -5 it takes p50 9 ms, at most 21 ms, and none is late
# (docs/notes/realtime-runs.md). Below 0 needs the privilege (systemd's Nice=, root); without it
# they run at 0. The recorder yields the CPU to all.
NICE = {"sim": 0, "drives": 0, "arm": 0, "capture": 0, "tracker": 0, "fsm": -5, "strategy": -5, "recorder": 10}
# SCHED_FIFO priorities, as the systemd drop-ins give them: the servo loop only. The whole
# frame-to-setpoint path there (capture, tracker, fsm at 40) starves the strategy engine on two
# cores: plans come late, and the returns fall from 97 % to 70.6 %.
REALTIME = {"arm": 50, "drives": 50}


def realtime(drives_in_arm_process: bool) -> dict[str, int]:
    """The SCHED_FIFO priorities to ask for: none while simulated drives share the arm's process
    (the "virtual" bus): at the servo's priority their heartbeat thread is held past the 250 ms
    heartbeat timeout, which stops the arm (in about one `ttbot sim` run in three on a 2-core host
    that permits SCHED_FIFO, and not without it). Real drives, and the simulated ones in their own
    process, keep their own time: the servo (and the drives' process) run at real-time priority."""
    return {} if drives_in_arm_process else REALTIME


ROBOT = ("arm", "capture", "tracker", "strategy", "fsm", "recorder")  # what runs on the robot
DEVICES = ("drives",)  # the simulated drives, behind the CAN bus as real ones are
SIMULATION = ("sim", *DEVICES, *ROBOT)  # with the physics stub


def factory(name: str) -> Callable[[Config], Node]:
    module, cls = SERVICES[name]
    return getattr(importlib.import_module(module), cls)


def key_names() -> tuple[str, ...]:
    """The key pairs of a key folder: one per service, one for the operator tools."""
    return (*SERVICES, OPERATOR)
