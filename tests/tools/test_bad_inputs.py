"""Bad input files and settings: one clear line on stderr and exit 2, never a traceback or a silent 0."""

from __future__ import annotations

import shutil

import pytest

from ttbot.config import config_dir
from ttbot.tools.cli import main


def fails_with_one_line(capsys, argv: list[str], *parts: str) -> str:
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ttbot: error: "), captured.err
    for part in parts:
        assert part in lines[0]
    return lines[0]


def test_config_check_on_a_binary_file_a_folder_and_a_non_utf8_overlay(capsys, tmp_path):
    binary = tmp_path / "bin.toml"
    binary.write_bytes(bytes(range(256)))
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes('[mode]\nname = "caf\xe9"\n'.encode("latin-1"))
    fails_with_one_line(capsys, ["config", "check", "--config", str(binary)], str(binary), "expected TOML text (UTF-8)")
    fails_with_one_line(capsys, ["config", "check", "--config", str(tmp_path)], "expected a TOML file, found a folder")
    fails_with_one_line(capsys, ["config", "check", "--config", str(latin1)], "found a byte 0xe9 at 18")


@pytest.mark.parametrize(
    ("setting", "parts"),
    [
        ("arm.urdf=robot/missing.urdf", ("arm.urdf: expected an existing file", "missing.urdf (no such file)")),
        ("can.eds=robot", ("can.eds: expected an existing file", "(a folder)")),
        ("cameras.cc.calibration_file=calib/cc.yaml", ("cameras.cc.calibration_file: expected an existing file",)),
        ("bus.endpoints.fsm=bogus://x", ("bus.endpoints.fsm", "unknown transport 'bogus'")),
        ("bus.plan_endpoint=tcp://robot:99999", ("bus.plan_endpoint", "port '99999'")),
        ("bus.endpoints.arm=ipc://", ("bus.endpoints.arm", "no address")),
        ("bus.heartbeat_period_s=1e-9", ("bus.heartbeat_period_s: expected a number >= 0.01",)),
        ("bus.heartbeat_timeout_s=0.6", ("bus.heartbeat_timeout_s: expected at least two heartbeat periods",)),
        ("fsm.plan_timeout_s=1e-9", ("fsm.plan_timeout_s: expected a number >= 0.001 (for a timeout), found 1e-09",)),
        ("fsm.servo_period_s=0.004", ("fsm.servo_period_s: expected one of the keys", "found an unknown key")),
        ("can.servo_rate_hz=1e-9", ("can.servo_rate_hz: expected a number >= 50",)),
        ("cameras.ca.fps=1e-9", ("cameras.ca.fps: expected a number >= 10",)),
        ("can.heartbeat_timeout_s=0.001", ("can.heartbeat_timeout_s: expected at least two heartbeats",)),
        ("hitting.plane_y_m=nan", ("hitting.plane_y_m: expected a finite number, found nan",)),
        ("physics.ball.k_d=inf", ("physics.ball.k_d: expected a finite number, found inf",)),
        ("limits.room_max_m=[4.0, -6.0, 4.0]", ("limits.room_max_m",)),
    ],
)
def test_config_check_fails_for_a_meaningless_setting(capsys, setting, parts):
    fails_with_one_line(capsys, ["config", "check", "--set", setting], "--set: ", *parts)


def test_non_finite_numbers_in_an_overlay_name_the_file(capsys, tmp_path):
    overlay = tmp_path / "nan.toml"
    overlay.write_text("[cameras.cb]\nposition_m = [1.6, -inf, 1.6]\n")
    fails_with_one_line(capsys, ["config", "check", "--config", str(overlay)], str(overlay), "cameras.cb.position_m[1]")


def test_a_missing_urdf_stops_every_command_with_one_line(capsys, tmp_path, monkeypatch):
    folder = tmp_path / "config"
    shutil.copytree(config_dir(), folder)
    (folder / "robot" / "arm7.urdf").unlink()
    monkeypatch.setenv("TTBOT_CONFIG_DIR", str(folder))
    for argv in (["config", "check"], ["designate", "--cid", "0.6"], ["sim", "--rallies", "1"]):
        fails_with_one_line(capsys, argv, "arm.urdf: expected an existing file", "arm7.urdf (no such file)")


@pytest.mark.parametrize(
    ("rows", "args", "parts"),
    [
        ("1.9,0.4\n" * 6, [], ("expected points that span an area", "found 6 points that are not")),
        ("".join(f"{1.0 + 0.5 * k},{0.1 + 0.1 * k}\n" for k in range(6)), [], ("points that span an area",)),
        ("1.0,0.1\n1.5,nan\n2.0,0.3\n2.5,0.9\n", [], ("expected finite points",)),
        ("1.0,0.1\n1.5,1e300\n2.0,0.3\n2.5,0.9\n", [], ("expected finite points",)),
        ("1.0,0.1\n1.5\n2.0,0.3\n2.5,0.9\n", [], ("expected numbers in every row",)),
        ("1.0,0.1\n1.5,0.5\n2.0,0.3\n2.5,0.9\n", ["--coverage", "-1"], ("--coverage", "expected a share in (0, 1]")),
        ("1.0,0.1\n1.5,0.5\n2.0,0.3\n2.5,0.9\n", ["--coverage", "nan"], ("--coverage",)),
    ],
    ids=["identical", "collinear", "nan", "1e300", "short_row", "coverage_-1", "coverage_nan"],
)
def test_region_fit_on_points_it_cannot_fit(capsys, tmp_path, rows, args, parts):
    points = tmp_path / "points.csv"
    points.write_text("Y,Z\n" + rows)
    fails_with_one_line(capsys, ["region", "fit", str(points), *args], *parts)


def test_region_fit_on_a_folder_and_a_binary_file(capsys, tmp_path):
    fails_with_one_line(capsys, ["region", "fit", str(tmp_path)], "expected a CSV file, found a folder")
    binary = tmp_path / "points.csv"
    binary.write_bytes(b"Y,Z\n\xff\xfe\x00")
    fails_with_one_line(capsys, ["region", "fit", str(binary)], "expected CSV text (UTF-8)")


def test_region_fit_still_fits_good_points(capsys, tmp_path):
    points = tmp_path / "points.csv"
    points.write_text("Y,Z\n1.0,0.1\n1.5,0.2\n2.0,0.6\n2.5,0.4\n3.0,0.9\n1.7,0.3\n")
    assert main(["region", "fit", str(points)]) == 0
    assert "[strategy.region]" in capsys.readouterr().out
