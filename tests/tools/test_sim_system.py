"""The whole system: `ttbot sim --rallies 20` in cooperative mode returns at least 90 % of the balls.

Seven processes in real time on the physics stub (rendered cameras, the real detector and
tracker, the state machine, the strategy engine, the arm on simulated CiA 402 drives over the
virtual CAN bus, the recorder); then the recording replays offline through the pipeline.
"""

from __future__ import annotations

import json

import pytest

from tools.cli import main


@pytest.mark.usefixtures("shared_data")
def test_twenty_cooperative_rallies_return_at_least_ninety_percent_and_replay(tmp_path, capsys):
    code = main(["sim", "--rallies", "20", "--mode", "cooperative", "--json", "--out", str(tmp_path)])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0, summary.get("problems")
    assert summary["completed"] and summary["rallies"] == 20
    assert summary["incoming"] >= 20
    assert summary["return_rate"] >= 0.9, summary  # the target (runs here: 97-98 %)
    # a sanity bound, not the issue's: 8-11 cm in 2026-12 sessions, 14-20 cm on today's machine with
    # the same code (its timing is worse: frame to setpoint p50 15-22 ms instead of 9-12)
    assert summary["landing_error_mean"] < 0.3
    assert summary["latency_ms"]["n"] > 0
    assert set(summary["latency_ms_by_cause"]) <= {"plan", "correction", "servo_correction", "recovery", "unrecorded"}
    assert summary["latency_ms_by_cause"]["servo_correction"]["n"] > 0  # the arm moved strokes itself
    assert (tmp_path / summary["plot"].split("/")[-1]).is_file()
    assert main(["replay", summary["recording"], "--offline", "--json"]) == 0
    replay = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert replay["observations"] > 1000 and replay["plans"] > 0 and not replay["truncated_recording"]
