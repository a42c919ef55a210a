"""`pip install .` puts one import package, ttbot, into an environment: another project's `app`
or `tools` package beside it keeps working, and so does ttbot."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def test_an_install_beside_other_packages_named_app_and_tools_imports_both(tmp_path):
    target = tmp_path / "site"
    build = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target", str(target),
         str(ROOT)],
        capture_output=True, text=True, timeout=300, env={**os.environ, "PIP_DISABLE_PIP_VERSION_CHECK": "1"},
        cwd=tmp_path,
    )  # fmt: skip
    assert build.returncode == 0, build.stderr
    installed = {p.name for p in target.iterdir() if (p / "__init__.py").exists()}
    assert installed == {"ttbot"}
    others = tmp_path / "others"
    for name in ("app", "tools"):
        (others / name).mkdir(parents=True)
        (others / name / "__init__.py").write_text(f"WHO = {name!r}\n")
    probe = (
        "import app, tools, ttbot, ttbot.services.runtime, ttbot.tools.cli, ttbot.settings\n"
        "print(app.WHO, tools.WHO, ttbot.__file__)"
    )
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(others), str(target)]),
        "TTBOT_CONFIG_DIR": str(ROOT / "config"),
    }
    run = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path
    )
    assert run.returncode == 0, run.stderr
    who_app, who_tools, where = run.stdout.split()
    assert (who_app, who_tools) == ("app", "tools")
    assert Path(where).is_relative_to(target)
