"""`ttbot arm probe`: every node on the bus with what it says it is; exit 1 when a joint is missing."""

from __future__ import annotations

import json
from dataclasses import replace

import canopen

from ttbot.arm.probe import probe
from ttbot.arm.servo_link import sim_drive_config
from ttbot.arm.sim_drives import DriveBank
from ttbot.config import config_dir
from ttbot.tools.cli import main


def test_the_probe_lists_every_simulated_drive_with_its_identity_state_and_modes(capsys):
    assert main(["arm", "probe", "--sim", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [n["node_id"] for n in out["nodes"]] == [1, 2, 3, 4, 5, 6, 7] and out["missing"] == []
    for n in out["nodes"]:
        assert n["device_type"] & 0xFFFF == 402 and n["product_code"] == 0x7402
        assert n["state"] == "SWITCH ON DISABLED" and "csp" in n["modes"] and n["errors"] == []


def test_a_drive_in_fault_shows_its_state_and_error_history(cfg):
    master, drives = canopen.Network(), canopen.Network()
    master.connect(interface="virtual", channel="probe-fault")
    drives.connect(interface="virtual", channel="probe-fault")
    try:
        bank = DriveBank(
            drives,
            [1, 2],
            config_dir() / cfg.can.eds,
            0.004,
            replace(sim_drive_config(cfg.can, cfg.clock), counts_per_rev=(524288.0,) * 2),
            [0, 0],
        )
        bank.fault(1, code=0x2310)
        reports = probe(master, 0.3)
        assert [r.node_id for r in reports] == [1, 2]
        assert reports[1].state == "FAULT" and reports[1].errors == [0x2310]
        assert reports[0].state == "SWITCH ON DISABLED" and reports[0].errors == []
    finally:
        master.disconnect()
        drives.disconnect()


def test_a_bus_where_the_configured_joints_do_not_answer_exits_1_naming_them(capsys):
    argv = ["arm", "probe", "--set", 'can.interface="virtual"', "--set", 'can.channel="nobody-here"', "--listen", "0.2"]
    assert main(argv) == 1
    out = capsys.readouterr().out
    assert "0 node(s) answered" in out and "missing: node 7 (joint 7) did not answer" in out
