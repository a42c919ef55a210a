"""The meaning check of a service's inputs (app/bus/meaning.py) from its config."""

from __future__ import annotations

from collections.abc import Iterable

from ttbot.arm.kinematics import ArmModel
from ttbot.bus.meaning import JointRanges, MeaningCheck
from ttbot.config.loader import config_dir
from ttbot.config.sections import Config

ARM_TOPICS = frozenset({"arm.command", "arm.state"})


def edge_check(cfg: Config, topics: Iterable[str]) -> MeaningCheck:
    """The check for a receiver of `topics`: the [limits] table, and the joint ranges of the
    arm's URDF when it takes arm.command or arm.state."""
    joints = None
    if ARM_TOPICS.intersection(topics):
        arm = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())
        joints = JointRanges(tuple(map(float, arm.q_min)), tuple(map(float, arm.q_max)), tuple(map(float, arm.dq_max)))
    return MeaningCheck(cfg.limits, joints)
