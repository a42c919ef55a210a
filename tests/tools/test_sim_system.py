"""The whole system: `ttbot sim --rallies 20` in cooperative mode, in real time, returns at least
90 % of the balls without falling behind its clock.

Eight processes on the physics stub (rendered cameras, the real detector and tracker, the state
machine, the strategy engine, the arm's servo, the simulated CiA 402 drives in a process of their
own behind the CAN bus between processes, the recorder); then the recording replays offline
through the pipeline, exports for Foxglove and makes a report.

The clock runs at time scale 1: a test on a slowed clock cannot see a regression of the
real-time path. `behind_clock` says how much of the session the host could not keep up with
(camera frames the capture skipped, arm states without a new drive sample). The target, at most
1 % each, is a speed target: it is measured where speed is (`ttbot bench --case system`, and
20-rally runs, docs/design/realtime.md), not asserted here. On a 2-core shared host the same code
skips from 0.2 % to 4.3 % of the frames depending on the hour (the machine's CPU per unit of work
varies by a third): a 1 % bound would pass or fail with the hour and say nothing about the code.
What this test asserts is that the real-time path has not collapsed: at most 10 % of the frames
skipped, and 90 % of the balls returned.
"""

from __future__ import annotations

import json

import pytest
from mcap.reader import make_reader

from ttbot.tools.cli import main

TIME_SCALE = 1.0
BEHIND_CLOCK_MAX = 0.10  # of the camera frames skipped, of the arm states stale: a collapse, not the 1 % target


@pytest.mark.usefixtures("shared_data")
def test_twenty_cooperative_rallies_return_at_least_ninety_percent_and_replay(tmp_path, capsys):
    argv = ["sim", "--rallies", "20", "--mode", "cooperative", "--time-scale", str(TIME_SCALE), "--json"]
    code = main([*argv, "--out", str(tmp_path)])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0, summary.get("problems")
    assert summary["completed"] and summary["rallies"] == 20
    assert summary["incoming"] >= 20
    assert summary["time_scale"] == TIME_SCALE
    # pytest shortens a long dict, so the figures that say why come first
    why = {
        k: summary[k]
        for k in ("return_rate", "behind_clock", "landing_error_mean", "misses", "problems")
        if k in summary
    }
    assert summary["return_rate"] >= 0.9, why
    assert max(summary["behind_clock"].values()) <= BEHIND_CLOCK_MAX, why
    # a sanity bound: 4-9 cm on the 2-core machine in real time
    assert summary["landing_error_mean"] < 0.3
    assert summary["latency_ms"]["n"] > 0
    assert set(summary["latency_ms_by_cause"]) <= {"plan", "correction", "servo_correction", "recovery", "unrecorded"}
    assert summary["latency_ms_by_cause"]["servo_correction"]["n"] > 0  # the arm moved strokes itself
    assert (tmp_path / summary["plot"].split("/")[-1]).is_file()
    assert main(["replay", summary["recording"], "--offline", "--json"]) == 0
    replay = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert replay["observations"] > 1000 and replay["plans"] > 0 and not replay["truncated_recording"]
    # every file of the session is valid MCAP for the standard reader, and becomes a Foxglove file and a report
    for path in summary["recordings"]:
        with open(path, "rb") as f:
            reader = make_reader(f)
            assert reader.get_summary().statistics.message_count == sum(1 for _ in reader.iter_messages()) > 1000
    assert main(["export", summary["recording"], "--out", str(tmp_path / "view.mcap")]) == 0
    assert main(["report", summary["recording"], "--out", str(tmp_path / "report")]) == 0
