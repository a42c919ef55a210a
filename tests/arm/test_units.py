"""Joint units to drive units, at the edge: counts per radian from the encoder and the gear, the
velocity actual value in counts/s or motor rpm."""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import replace

import numpy as np
import pytest

from ttbot.arm.kinematics import ArmModel
from ttbot.arm.servo_link import ServoLink
from ttbot.arm.units import JointUnits
from ttbot.config import config_dir

CHANNELS = itertools.count()


def test_counts_per_radian_come_from_the_encoder_and_the_gear():
    units = JointUnits((4096.0, 524288.0), (100.0, 1.0))
    assert units.counts_per_rad == pytest.approx([4096 * 100 / (2 * math.pi), 524288 / (2 * math.pi)])
    q = np.array([0.3, -1.2])
    assert units.from_counts(units.to_counts(q)) == pytest.approx(q, abs=1e-4)
    assert units.motor_rpm(np.array([2 * math.pi, 2 * math.pi])) == pytest.approx([6000.0, 60.0])


def test_a_velocity_in_motor_rpm_is_a_joint_speed_through_the_gear():
    units = JointUnits((4096.0,), (50.0,), "rpm")
    assert units.velocity_from_drive(np.array([3000.0])) == pytest.approx([3000.0 * 2 * math.pi / 60 / 50])


@pytest.mark.parametrize("unit", ["counts/s", "rpm"])
def test_the_servo_reads_joint_speeds_in_either_velocity_unit(cfg, unit):
    arm = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())
    can = replace(
        cfg.can,
        channel=f"ttbot-units-{next(CHANNELS)}",
        interface="virtual",
        simulated=True,
        velocity_unit=unit,
        gear_ratio=(20.0,) * 7,
        encoder_counts_per_rev=(4096.0,) * 7,
    )
    link = ServoLink(can, arm, config_dir())
    link.open()
    try:
        q0 = link.bring_up()
        v = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # rad/s: 95.5 motor rpm
        t0 = time.time()
        speeds = []
        for k in range(60):
            slot = t0 + k * link.period  # a timer's grid: sampled at the slot, as the servo does
            time.sleep(max(0.0, slot - time.time()))
            link.cycle(q0 + v * (slot - t0), time.time())
            speeds.append(link.velocities()[0])
        assert np.median(speeds[20:]) == pytest.approx(0.5, rel=0.1)
    finally:
        link.close()
