"""`ttbot keys init`: a key pair per service and one for the operator tools, private to this user."""

from __future__ import annotations

import subprocess
import sys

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
