"""Exit statuses and what the commands hand on: a cut-off recording replayed is exit 2 after its
summary; the rally counts `ttbot sim` gives its processes come from its options, else the config."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tests.record.test_session import write
from ttbot.record.summary import summarise
from ttbot.settings import load_config
from ttbot.tools import sim_cmd
from ttbot.tools.cli import main


def test_replay_of_a_cut_off_recording_prints_what_it_read_and_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "cut.mcap"
    write(path, 500)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # mid-chunk, as a killed recorder leaves it
    assert main(["replay", str(path), "--offline", "--json"]) == 2
    out = capsys.readouterr()
    result = json.loads(out.out.strip().splitlines()[-1])
    assert result["truncated_recording"] and 0 < result["observations"] < 500
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"ttbot: error: {path}: cut off after ")
    assert f"{result['observations']} messages" in lines[0] and f"ttbot record recover {path}" in lines[0]


def child_rally(*sets: str, options: tuple[str, ...] = ()) -> tuple[int, int]:
    """sim.rally.rallies and max_rally of the config `ttbot sim` hands its processes (run's order:
    the command line's --set, then the session's settings)."""
    parser = argparse.ArgumentParser()
    sim_cmd.register(parser.add_subparsers(), argparse.ArgumentParser(add_help=False))
    args = parser.parse_args(["sim", *options])
    cfg = load_config([], list(sets))
    settings = sim_cmd.session_settings(args, cfg, Path("sim.mcap"), Path("run"))
    rally = load_config([], [*sets, *settings]).sim.rally
    return rally.rallies, rally.max_rally


def test_sim_hands_its_processes_the_rally_counts_of_set_unless_its_options_say_otherwise():
    assert child_rally("sim.rally.max_rally=300", "sim.rally.rallies=2") == (2, 300)
    assert child_rally("sim.rally.max_rally=300", options=("--max-rally", "7", "--rallies", "3")) == (3, 7)
    assert child_rally() == (5, 5)  # the config's rallies 0 (forever): ttbot sim plays 5 and ends


def test_a_landing_plot_that_cannot_be_written_is_a_problem_line_not_a_crash(cfg, tmp_path):
    """A full disk (here: a folder that is not there) skips the plot with one problem line; the
    summary is printed all the same."""
    problems: list[str] = []
    summary = summarise([])
    assert sim_cmd.write_plot(summary, cfg, tmp_path / "gone" / "landings.png", problems) is None
    assert len(problems) == 1 and problems[0].startswith("the landing plot was not written: ")
    assert sim_cmd.write_plot(summary, cfg, tmp_path / "landings.png", []) == str(tmp_path / "landings.png")
