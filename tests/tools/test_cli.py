"""The ttbot command line: config show/check, bench JSON, the sim demo."""

from __future__ import annotations

import json
import subprocess
import sys

from ttbot.tools.cli import main


def ttbot(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ttbot.tools.cli", *args], capture_output=True, text=True, timeout=300)


def test_config_check_accepts_the_default_and_reports_bad_config_in_one_line(tmp_path):
    assert ttbot("config", "check").returncode == 0
    bad = tmp_path / "bad.toml"
    bad.write_text("[physics.ball]\nk_d = -1.0\n")
    out = ttbot("config", "check", "--config", str(bad))
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        f"ttbot: error: {bad}: physics.ball.k_d: expected a number >= 0 and <= 1, found -1.0"
    ]


def test_config_show_prints_toml_that_loads_back(tmp_path, capsys):
    assert main(["config", "show", "--set", "physics.ball.k_d=0.125"]) == 0
    shown = tmp_path / "shown.toml"
    shown.write_text(capsys.readouterr().out)
    lines = {line.split(" = ")[0]: line for line in shown.read_text().splitlines() if " = " in line}
    assert lines["k_d"].endswith("(--set)") and "drag" in lines["k_d"]  # its comment, where its value came from
    assert lines["racket_frame"].endswith("(config/default.toml)") and lines["ik_damping"].endswith("(default)")
    assert main(["config", "check", "--config", str(shown)]) == 0
    assert main(["config", "show", "--json", "--config", str(shown)]) == 0
    assert json.loads(capsys.readouterr().out.split("\n", 1)[1])["physics"]["ball"]["k_d"] == 0.125


def test_bench_json_last_line_has_machine_and_cases(capsys):
    assert main(["bench", "--case", "physics.", "--runs", "3", "--budget", "0", "--json"]) == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"cpu_count", "python", "numpy"} <= set(last["machine"])
    assert set(last["cases"]) == {"physics.plane_crossing", "physics.batch_1000"}
    for case in last["cases"].values():
        assert case["runs"] >= 3
        assert 0 < case["median_s"] <= case["p90_s"]


def test_the_fsm_correction_case_times_a_real_correction(capsys):
    assert main(["bench", "--case", "system.fsm_correction", "--runs", "3", "--budget", "0", "--json"]) == 0
    case = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["cases"]["system.fsm_correction"]
    assert case["runs"] >= 3 and 0 < case["median_s"] < 1.0


def test_the_operator_commands_load_neither_the_arm_model_nor_the_viewer():
    """`ttbot status` answers in a fraction of a second: importing pinocchio, scipy and the
    Foxglove SDK alone took 0.5 s of its 1.1 s here."""
    heavy = "{'pinocchio', 'scipy', 'foxglove'}"
    code = f"import sys, ttbot.tools.cli, ttbot.tools.service_cmd; print(sorted({heavy} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
