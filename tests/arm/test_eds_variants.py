"""Drives of other vendors: the whole bring-up, a strike and a quick stop on EDS files that name
every object differently, lack the optional ones, or fix their PDO maps; and one clear line for a
drive that is not what the servo needs."""

from __future__ import annotations

import itertools
import time
from dataclasses import replace

import numpy as np
import pytest

from tests.arm import eds_variants
from tests.services.intents import BALL, NORMAL, RADIUS, strike_intent
from ttbot.arm.kinematics import ArmModel
from ttbot.arm.servo_link import ServoLink
from ttbot.arm.strike import face_centre
from ttbot.bus.messages import ArmLease
from ttbot.config import config_dir
from ttbot.errors import DeviceError
from ttbot.services.arm import ArmNode

CHANNELS = itertools.count()


def can_for(cfg, eds, **more):
    more.setdefault("cycle_deadline_s", 1.0)  # this test's loop may stall on a busy host: not what it tests
    return replace(
        cfg.can, eds=str(eds), channel=f"ttbot-eds-{next(CHANNELS)}", simulated=True, interface="virtual", **more
    )


def run(node: ArmNode, cycles: int) -> list[np.ndarray]:
    """The servo loop in real time with the fsm's lease; the measured joints of each cycle."""
    measured = []
    for _ in range(cycles):
        now = time.time()
        node.on_message(ArmLease(t=now, state="striking"), now)
        node.on_tick(now)
        measured.append(node.link.positions())
        time.sleep(max(0.0, now + node.tick_period_s - time.time()))
    return measured


def closest(path: np.ndarray, point: np.ndarray) -> float:
    """Distance (m) from point to the polyline path (N x 3): the drives move between the samples,
    and a cycle that stalls on a busy host makes a longer step, not a miss."""
    a, b = path[:-1], path[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", point - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - point, axis=1)))


@pytest.mark.parametrize("kind", ["renamed", "minimal", "fixed"])
def test_bring_up_a_strike_and_a_quick_stop_work_on_another_vendors_eds(cfg, tmp_path, kind):
    eds = eds_variants.variant(kind, tmp_path)
    node = ArmNode(replace(cfg, can=can_for(cfg, eds), safety=replace(cfg.safety, auto_reset=False)))
    try:
        node.start(time.time())
        assert node.link.states() == ["OPERATION ENABLED"] * 7
        assert node.link.skipped if kind == "minimal" else True  # what it lacks is said, not fatal
        now = time.time()
        node.on_message(strike_intent(now, ahead_s=0.35), now)
        assert node.motion.wait_idle()  # the arm planned the stroke: the next cycle takes it over
        measured = run(node, int(0.45 / node.tick_period_s))
        assert node.counters()["strokes"] == 1
        hit = face_centre(BALL, NORMAL, RADIUS)
        assert closest(np.array([node.arm.racket(q)[0] for q in measured]), hit) < 0.01  # through the hit point
        node.link.bank.fault(3)
        run(node, 6)
        assert "node 4: EMCY" in node.link.fault
        assert [d.state for d in node.link.bank.drives].count("QUICK STOP ACTIVE") == 6
    finally:
        node.close()


def bring_up(cfg, eds, **more) -> ServoLink:
    arm = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())
    link = ServoLink(can_for(cfg, eds, **more), arm, config_dir())
    link.open()
    try:
        link.bring_up()
    finally:
        link.close()
    return link


def test_a_missing_required_object_stops_bring_up_naming_node_index_and_eds(cfg, tmp_path):
    eds = eds_variants.read()
    for section in list(eds.sections()):
        if section.upper().startswith("6064"):
            eds.remove_section(section)
    path = eds_variants.write(eds, tmp_path / "no-position.eds")
    with pytest.raises(DeviceError, match=r"node 1 \(no-position.eds\): the EDS lacks the required object 0x6064"):
        bring_up(cfg, path)


@pytest.mark.parametrize(
    ("section", "key", "value", "message"),
    [
        ("1000", "DefaultValue", "0x00020191", "is not a CiA 402 drive"),
        ("6502", "DefaultValue", "0x00000001", "lack cyclic synchronous position"),
    ],
)
def test_a_drive_that_is_not_what_the_servo_needs_is_refused_before_it_is_enabled(
    cfg, tmp_path, section, key, value, message
):
    eds = eds_variants.read()
    eds.set(section, key, value)
    with pytest.raises(DeviceError, match=message):
        bring_up(cfg, eds_variants.write(eds, tmp_path / "other.eds"))


def test_a_drive_of_another_vendor_than_configured_is_refused(cfg, tmp_path):
    path = eds_variants.write(eds_variants.read(), tmp_path / "ours.eds")
    with pytest.raises(DeviceError, match="vendor id 0x00000000, the config expects 0x0000ABCD"):
        bring_up(cfg, path, vendor_id=0xABCD)


def test_a_fixed_mapping_without_room_for_a_needed_object_is_named(cfg, tmp_path):
    eds = eds_variants.fixed_mappings(eds_variants.read())
    for section in list(eds.sections()):
        if section.upper().startswith(("1801", "1A01")):
            eds.remove_section(section)  # only the fixed TPDO 1: nowhere to put the velocity
    path = eds_variants.write(eds, tmp_path / "one-tpdo.eds")
    with pytest.raises(DeviceError, match=r"no TPDO left to carry 0x606C \(velocity actual value\)"):
        bring_up(cfg, path)
