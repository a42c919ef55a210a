"""The CANopen servo link against simulated CiA 402 drives on a virtual CAN bus.

Real protocol exchanges on python-can's virtual interface: NMT, SDO, PDO, SYNC, heartbeat
and EMCY between canopen's master nodes and LocalNode drives.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import replace

import can
import numpy as np
import pytest

from ttbot.arm.kinematics import ArmModel
from ttbot.arm.servo_link import MAX_FRAMES_PER_CYCLE, ServoLink
from ttbot.arm.sim_drives import DriveBank
from ttbot.arm.strike import plan_strike
from ttbot.clock import Clock
from ttbot.config import config_dir
from ttbot.errors import DeviceError

CHANNELS = itertools.count()


@pytest.fixture
def arm(cfg) -> ArmModel:
    return ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())


@pytest.fixture
def link(cfg, arm):
    # a long cycle deadline: these tests' own loops stall now and then on a busy host (the deadline has its tests)
    can_cfg = replace(
        cfg.can, channel=f"ttbot-test-{next(CHANNELS)}", simulated=True, interface="virtual", cycle_deadline_s=1.0
    )
    servo = ServoLink(can_cfg, arm, config_dir())
    servo.open()
    yield servo
    servo.close()


def wait_for(predicate, timeout_s: float = 1.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


def test_bring_up_enables_every_drive_in_cyclic_synchronous_position_mode(link, arm):
    q = link.bring_up()
    assert link.states() == ["OPERATION ENABLED"] * 7
    assert q == pytest.approx(arm.q_wait, abs=1e-4)  # the simulated arm rests in the waiting posture
    for node, drive in zip(link.nodes, link.bank.drives, strict=True):
        assert node.sdo[0x6060].raw == 8 and node.sdo[0x6061].raw == 8
        assert drive.node.nmt.state == "OPERATIONAL"
        assert [layout.objects for layout in drive.rx] == [((0x6040, 0), (0x607A, 0))]
        assert [layout.objects for layout in drive.tx] == [((0x6041, 0), (0x6064, 0)), ((0x606C, 0),)]
        assert drive.get(0x1016, 1) == (127 << 16) | 100  # it watches the master's heartbeat
        assert node.nmt.timestamp is not None and time.time() - node.nmt.timestamp < 0.1  # heartbeats
    assert link.check(time.time()) == ""


def cycles(link, n: int, q=None, read: bool = False) -> None:
    """n servo cycles in real time at the measured position (or q), each reading the bus first if `read`."""
    for _ in range(n):
        now = time.time()
        if read:
            link.receive(now)
        link.cycle(link.positions() if q is None else q, now)
        time.sleep(max(0.0, now + link.period - time.time()))


@pytest.fixture
def slowed_link(cfg, arm):
    """A link on a clock at a tenth of real time (app/clock.py), the drives in its process: what
    these tests assert is the tracking, not the host. A stall of the test's own loop longer than
    four servo periods is a jump of the trajectory to the limiter, which clamps it and cuts the
    path's corner: at a quarter speed that happens in most runs on a host at load 9."""
    # a long cycle deadline: these tests' own loops stall now and then on a busy host (the deadline has its tests)
    can_cfg = replace(
        cfg.can, channel=f"ttbot-test-{next(CHANNELS)}", simulated=True, interface="virtual", cycle_deadline_s=1.0
    )
    servo = ServoLink(can_cfg, arm, config_dir(), Clock(scale=0.1, epoch_s=time.time()))
    servo.open()
    yield servo
    servo.close()


def test_a_strike_is_tracked_by_the_drives_within_1_cm_of_its_path(slowed_link, arm):
    link = slowed_link
    q0 = link.bring_up()
    centre, normal = np.array([0.45, -1.2, 0.35]), np.array([0.0, 0.95, 0.3]) / np.linalg.norm([0.0, 0.95, 0.3])
    strike = plan_strike(arm, 0.0, q0, np.zeros(7), 0.4, centre, normal, 1.5 * normal)
    commanded = np.array([arm.racket(strike.at(t))[0] for t in np.linspace(0.0, strike.t_end, 2000)])
    measured = []
    clock, start = link.clock, time.time()
    t0, wall_period = clock.at(start), clock.wall_period(link.period)
    for k in range(int((strike.t_end + 0.1) / link.period)):  # one setpoint per servo cycle, at its slot
        slot = start + k * wall_period  # a timer's grid, sampled at the slot as the servo does
        time.sleep(max(0.0, slot - time.time()))
        now = clock.at(time.time())
        link.cycle(strike.at(min(clock.at(slot) - t0, strike.t_end)), now)
        assert link.check(now) == ""
        measured.append(link.positions())
    actual = np.array([arm.racket(q)[0] for q in measured])
    off_path = [float(np.min(np.linalg.norm(commanded - p, axis=1))) for p in actual]
    assert max(off_path) < 0.01
    # the drives end in the waiting posture (on a busy host their last SYNCs may still be on the way)
    home = arm.racket(arm.q_wait)[0]
    for _ in range(100):
        link.cycle(strike.at(strike.t_end), link.clock.at(time.time()))
        time.sleep(link.clock.wall_period(link.period))
        if np.linalg.norm(arm.racket(link.positions())[0] - home) < 0.005:
            break
    assert np.linalg.norm(arm.racket(link.positions())[0] - home) < 0.005
    assert not link.limiter.counts  # the planner's trajectory never needed clamping


def test_a_late_host_cycle_keeps_the_joint_speed_of_the_trajectory(slowed_link):
    """Cycles sample the trajectory at their timer slots, as the servo does (app/arm/cycle.py); one
    comes 3 periods late (a busy host): the limiter sees the same speed over those periods and
    the drives run for them."""
    link, clock = slowed_link, slowed_link.clock
    q0 = link.bring_up()
    v = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # rad/s
    t0 = clock.at(time.time())
    wall_period, start = clock.wall_period(link.period), time.time()
    speeds = []
    for k in range(40):
        slot = start + (k + 1 + 2 * (k >= 25)) * wall_period  # a timer's grid; two slots missed at k = 25
        time.sleep(max(0.0, slot - time.time()))
        now = clock.at(time.time())
        link.cycle(q0 + v * (clock.at(slot) - t0), now)  # sampled at the slot, as the servo does
        assert wait_for(lambda now=now: link.sampled_at() >= now - 1e-3, 1.0)
        speeds.append(link.velocities()[0])
    assert not link.limiter.counts
    # the late cycle itself: a drive that ran for one period would report 3x the speed
    assert speeds[25] == pytest.approx(0.5, rel=0.1)
    assert np.median(speeds[30:]) == pytest.approx(0.5, rel=0.05)


def test_slowed_drives_run_in_simulated_time(slowed_link):
    """At time scale 0.1 (app/clock.py) the servo cycles every 40 ms of wall time and 4 ms of
    simulated time: the drives move one simulated period per SYNC, so the joint speed
    they report is the trajectory's in simulated seconds (the setpoints on the SYNC grid, as the
    servo samples them)."""
    link, clock = slowed_link, slowed_link.clock
    q0 = link.bring_up()
    v = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # rad/s of simulated time
    t0 = clock.at(time.time())
    wall_period, start = clock.wall_period(link.period), time.time()
    speeds = []
    for k in range(30):
        slot = start + (k + 1) * wall_period
        time.sleep(max(0.0, slot - time.time()))
        wall = time.time()
        link.cycle(q0 + v * (clock.at(slot) - t0), clock.at(wall))
        assert wait_for(lambda wall=wall: link.sampled_at() >= clock.at(wall) - 1e-3, 1.0)
        speeds.append(link.velocities()[0])
        assert link.check(clock.at(wall)) == ""  # heartbeats are judged in simulated seconds too
    assert not link.limiter.counts
    assert np.median(speeds[5:]) == pytest.approx(0.5, rel=0.1)


def test_an_emcy_stops_the_arm_with_quick_stop_and_nothing_more_is_commanded(link):
    q = link.bring_up()
    link.bank.fault(2)
    assert wait_for(lambda: link.check(time.time()) != "")
    assert "EMCY 0x7300" in link.fault
    cycles(link, 5)
    assert [d.state for d in link.bank.drives].count("QUICK STOP ACTIVE") == 6
    assert link.bank.drives[2].state == "FAULT"
    assert link.cycle(q, time.time()) is None  # no setpoint is sent once stopped, only quick stop


def test_a_slowed_link_judges_a_silent_heartbeat_in_simulated_seconds(cfg, arm):
    """At time scale 0.5 the 0.25 s heartbeat timeout is 0.5 s of wall time: a silence of 0.3 s
    is 0.15 simulated seconds and no fault; after 0.6 s it is one."""
    clock = Clock(scale=0.5, epoch_s=time.time())
    # a long cycle deadline: these tests' own loops stall now and then on a busy host (the deadline has its tests)
    can_cfg = replace(
        cfg.can, channel=f"ttbot-test-{next(CHANNELS)}", simulated=True, interface="virtual", cycle_deadline_s=1.0
    )
    link = ServoLink(can_cfg, arm, config_dir(), clock)
    link.open()
    try:
        link.bring_up()
        link.bank.silence(5)
        silent_from = time.time()
        time.sleep(0.3)
        assert link.check(clock.at(time.time())) == ""
        time.sleep(max(0.0, silent_from + 0.6 - time.time()))
        assert "node 6: no heartbeat" in link.check(clock.at(time.time()))
    finally:
        link.close()


def test_a_drive_that_refuses_to_enable_fails_bring_up_with_quick_stop(link):
    link.bank.drives[0].refuse_enable = True
    with pytest.raises(DeviceError, match="node 1 stays in SWITCHED ON"):
        link.bring_up()
    assert link.fault
    cycles(link, 3)
    assert all(d.state != "OPERATION ENABLED" for d in link.bank.drives)


def test_the_drive_bank_sends_each_pdo_as_one_frame_per_sync(link):
    link.bring_up()
    assert isinstance(link.bank, DriveBank)
    before = [d.syncs for d in link.bank.drives]
    cycles(link, 20)
    assert all(d.syncs - b >= 19 for d, b in zip(link.bank.drives, before, strict=True))
    stamps = link.stamp.copy()
    cycles(link, 2)
    assert np.all(link.stamp > stamps)  # every drive's position TPDO came at each SYNC


def test_read_in_cycle_the_drives_answers_wait_on_the_bus_until_the_cycle_reads_them(link):
    link.bring_up()
    link.read_in_cycle()
    assert link.network.notifier is None  # no receive thread: nothing reads the bus but the cycle
    stamps = link.stamp.copy()
    link.cycle(link.positions(), time.time())  # setpoints and the SYNC: the drives answer it
    time.sleep(0.05)
    assert (link.stamp == stamps).all()  # their answers wait on the bus
    assert link.receive(time.time()) >= 7  # a position TPDO from every drive (and what else came)
    assert (link.stamp > stamps).all()
    assert link.receive(time.time()) == 0
    cycles(link, 10, read=True)  # a cycle that reads first keeps every drive enabled and fresh
    assert link.check(time.time()) == "" and link.states() == ["OPERATION ENABLED"] * 7


def test_read_in_cycle_a_frame_a_callback_fails_on_is_counted_and_the_others_are_read(link):
    link.bring_up()
    link.read_in_cycle()
    link.receive(time.time())

    def failing(can_id, data, timestamp):
        raise ValueError("a callback that fails")

    link.network.subscribe(0x7FE, failing)
    for msg in [can.Message(arbitration_id=i, data=b"\x05", is_extended_id=False) for i in (0x7FE, 0x701)]:
        link.bank.network.bus.send(msg)
    beat = link.nodes[0].nmt.timestamp
    assert link.receive(time.time()) >= 2  # (a heartbeat may have come too)
    assert link.receive_errors == 1
    assert link.nodes[0].nmt.timestamp > beat  # the heartbeat after the bad frame was read
    assert link.check(time.time()) == ""


def test_read_in_cycle_a_flood_is_read_over_several_cycles_and_a_failing_bus_stops_the_arm(link, monkeypatch):
    link.bring_up()
    link.read_in_cycle()
    link.receive(time.time())
    for _ in range(MAX_FRAMES_PER_CYCLE + 100):
        link.bank.network.bus.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
    assert link.receive(time.time()) == MAX_FRAMES_PER_CYCLE  # a cycle is not held up by a flood
    assert 100 <= link.receive(time.time()) < MAX_FRAMES_PER_CYCLE  # the rest (and heartbeats since)

    def broken(timeout=None):
        raise can.CanOperationError("the adapter is gone")

    monkeypatch.setattr(link.network.bus, "recv", broken)
    link.receive(time.time())
    assert link.fault == "CAN receive failed: the adapter is gone" and link.fault_kind == "communication"
