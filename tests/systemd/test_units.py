"""The systemd units pass `systemd-analyze verify` without a single warning."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ttbot.services.registry import SERVICES

UNITS = Path(__file__).resolve().parents[2] / "systemd"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed here")
def test_every_unit_verifies_without_warnings(tmp_path):
    shutil.copytree(UNITS, tmp_path / "units")
    template = tmp_path / "units" / "ttbot@.service"
    ttbot = Path(sys.executable).with_name("ttbot")  # the installed entry point stands for /opt/ttbot's
    template.write_text(template.read_text().replace("/opt/ttbot/.venv/bin/ttbot", str(ttbot)))
    units = [str(tmp_path / "units" / "ttbot.target")] + [
        str(tmp_path / "units" / f"ttbot@{n}.service") for n in SERVICES
    ]
    result = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", *units], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "" and result.stderr.strip() == "", result.stdout + result.stderr


def test_the_target_pulls_in_every_robot_service():
    from ttbot.services.registry import ROBOT

    wants = next(line for line in (UNITS / "ttbot.target").read_text().splitlines() if line.startswith("Wants="))
    assert sorted(w.removeprefix("ttbot@").removesuffix(".service") for w in wants[6:].split()) == sorted(ROBOT)


def test_each_services_nice_level_is_the_one_its_unit_gives_it():
    """`ttbot up` and the units schedule the processes alike (services/registry.py NICE)."""
    from ttbot.services.registry import NICE

    for name, nice in NICE.items():
        drop_ins = sorted((UNITS / f"ttbot@{name}.service.d").glob("*.conf"))
        levels = [line for f in drop_ins for line in f.read_text().splitlines() if line.startswith("Nice=")]
        assert levels == ([f"Nice={nice}"] if nice else []), name
