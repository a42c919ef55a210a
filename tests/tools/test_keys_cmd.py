"""`ttbot keys init`: a key pair per service and one for the operator tools, private to this user."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from ttbot.services.registry import key_names


def keys(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ttbot.tools.cli", "keys", *args], capture_output=True, text=True, timeout=120
    )


def test_keys_init_makes_every_pair_private_keeps_them_and_replaces_them_only_when_forced(tmp_path):
    folder = tmp_path / "keys"
    made = keys("init", "--dir", str(folder))
    n = len(key_names())  # every service and the operator tools
    assert made.returncode == 0 and made.stdout.startswith(f"ttbot keys: {n} key pair(s) made in {folder}")
    assert folder.stat().st_mode & 0o777 == 0o700
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        f"{n}{suffix}" for n in key_names() for suffix in (".key", ".key_secret")
    )
    assert all((folder / f"{n}.key_secret").stat().st_mode & 0o777 == 0o600 for n in key_names())
    before = (folder / "fsm.key").read_text()
    kept = keys("init", "--dir", str(folder))
    assert kept.returncode == 0 and "0 key pair(s) made" in kept.stdout and f"{n} kept" in kept.stdout
    assert (folder / "fsm.key").read_text() == before
    assert keys("init", "--dir", str(folder), "--force").returncode == 0
    assert (folder / "fsm.key").read_text() != before


def test_keys_init_refuses_a_folder_others_may_read_with_one_line(tmp_path):
    folder = tmp_path / "open"
    folder.mkdir()
    folder.chmod(0o755)
    result = keys("init", "--dir", str(folder))
    assert result.returncode == 2 and result.stdout == ""
    assert (
        result.stderr
        == f"ttbot: error: key folder {folder} has mode 0755, others may use it: refused (chmod 0700 {folder})\n"
    )


def test_keys_init_makes_missing_parents_private_too_and_says_so(tmp_path):
    folder = tmp_path / "run" / "keys"
    made = keys("init", "--dir", str(folder))
    assert made.returncode == 0 and f"made {tmp_path / 'run'} (0700)" in made.stdout
    assert (tmp_path / "run").stat().st_mode & 0o777 == 0o700
    assert folder.stat().st_mode & 0o777 == 0o700


@pytest.mark.parametrize("under", ["a file", "/proc"])
def test_keys_init_on_a_folder_that_cannot_be_made_is_one_line_with_the_reason(tmp_path, under):
    if under == "a file":
        (tmp_path / "afile").write_text("")
        folder, reason = tmp_path / "afile" / "keys", "Not a directory"
    else:
        folder, reason = Path("/proc/ttbot-keys"), "No such file or directory"
    result = keys("init", "--dir", str(folder))
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr == f"ttbot: error: key folder {folder} cannot be made: {folder}: {reason}\n"
