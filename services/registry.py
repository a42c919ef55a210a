"""The services by name, imported lazily (python-can's backend table): `ttbot service NAME`."""

from __future__ import annotations

import importlib
from collections.abc import Callable

from app.config import Config
from services.runtime import Node

SERVICES: dict[str, tuple[str, str]] = {
    "sim": ("services.sim", "SimNode"),
    "arm": ("services.arm", "ArmNode"),
    "capture": ("services.capture", "CaptureNode"),
    "tracker": ("services.tracker", "TrackerNode"),
    "strategy": ("services.strategy", "StrategyNode"),
    "fsm": ("services.fsm", "FsmNode"),
    "recorder": ("services.recorder", "RecorderNode"),
}
# scheduling priority (nice) of each process: the servo, the stub and the perception chain first;
# the recorder yields the CPU to them
NICE = {"sim": 0, "arm": 0, "capture": 0, "tracker": 0, "fsm": 0, "strategy": 0, "recorder": 10}
# SCHED_FIFO priorities, as the systemd drop-ins give them: the servo loop only. Putting the whole
# frame-to-setpoint path there (capture, tracker, fsm at 40) starved the strategy engine on two
# cores: plans came late and 20 rallies returned 70.6 % instead of 97 %.
REALTIME = {"arm": 50}


def realtime(simulated_drives: bool) -> dict[str, int]:
    """The SCHED_FIFO priorities to ask for: none while the drives are simulated. They run inside
    the arm's process (app/arm/sim_drives.py), and at the servo's priority their heartbeat threads
    were held past the 250 ms heartbeat timeout, which stops the arm: in 4 of 11 `ttbot sim` runs
    on a 2-core VM that permits SCHED_FIFO, against 0 of 7 without it. Real drives send their own."""
    return {} if simulated_drives else REALTIME


ROBOT = ("arm", "capture", "tracker", "strategy", "fsm", "recorder")  # what runs on the robot
SIMULATION = ("sim", *ROBOT)  # with the physics stub


def factory(name: str) -> Callable[[Config], Node]:
    module, cls = SERVICES[name]
    return getattr(importlib.import_module(module), cls)
