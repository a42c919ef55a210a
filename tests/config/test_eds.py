"""The EDS named by can.eds is read once at config load: a file canopen cannot use as a drive's
is one line naming can.eds, the file and why, exit 2, for `ttbot config check` and `ttbot arm probe`."""

from __future__ import annotations

from pathlib import Path

import pytest

from ttbot.config import config_dir
from ttbot.tools.cli import main


def bad_eds(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / f"{kind}.eds"
    if kind == "garbage":
        path.write_bytes(bytes(range(256)) * 4)
    elif kind == "empty":
        path.write_bytes(b"")
    else:  # the vendor id's DefaultValue is not a number
        text = (config_dir() / "robot" / "cia402_drive.eds").read_text()
        section = text.index("[1018sub1]")
        start = text.index("DefaultValue=", section)
        end = text.index("\n", start)
        path.write_text(text[:start] + "DefaultValue=not-a-number" + text[end:])
    return path


@pytest.mark.parametrize(
    ("kind", "reason"),
    [
        ("garbage", "'utf-8' codec can't decode byte 0x80"),
        ("empty", "it lacks the required objects 0x6060 (modes of operation)"),
        ("bad_value", "0x1018sub1 (Vendor-ID): DefaultValue=not-a-number is not a value of its data type"),
    ],
)
@pytest.mark.parametrize("command", [["config", "check"], ["arm", "probe", "--sim"]])
def test_an_eds_canopen_cannot_use_is_one_line_naming_can_eds_the_file_and_why_exit_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, kind: str, reason: str, command: list[str]
) -> None:
    eds = bad_eds(tmp_path, kind)
    assert main([*command, "--set", f'can.eds="{eds}"']) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("ttbot: error: --set: can.eds: expected an EDS canopen reads, found ")
    assert f"{eds}: {reason}" in lines[0]


def test_the_robots_own_eds_passes_the_check(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "check"]) == 0
    assert capsys.readouterr().out.startswith("config OK")
