"""`ttbot report`: one self-contained page whose images all decode, with the session's figures; in
headless Chromium with no script error and no broken image (skipped without Chromium: `make
report-check` installs it and runs this check)."""

from __future__ import annotations

import base64
import io
import os
import re
from html.parser import HTMLParser
from pathlib import Path

import matplotlib.image
import pytest

from ttbot.bus.messages import ArmCommand, ArmState, FsmState, Heartbeat, PlanReply, SimEvent
from ttbot.record.report import build
from ttbot.record.session import SessionWriter, read_complete
from ttbot.tools import report_check
from ttbot.tools.report_cmd import write_report

REQUIRED = os.environ.get("REPORT_CHECK_REQUIRED") == "1"  # make report-check: no skipping


def session(path: Path, cpu: bool, scale: float = 0.5) -> Path:
    """Three rallies: two returns landing near their targets, a miss; the fsm's states; latencies; beats."""
    w = SessionWriter(path, 4096, time_scale=scale)
    t = 100.0

    def put(msg, dt=0.01):
        nonlocal t
        t += dt
        w.write(msg, t)

    for k in range(3):
        put(SimEvent(t=t, kind="incoming", rally=k + 1, returns=0, ball_id=k + 1))
        put(FsmState(t=t, state="tracking", previous="waiting", reason="ball seen"))
        put(PlanReply(request_id=k, ok=True, p_target=(0.0, 0.8, 0.02), t_hit=t + 0.3, cid=0.37))
        put(FsmState(t=t, state="striking", previous="tracking", reason="plan"))
        put(ArmCommand(seq=k + 1, kind="strike", cause="plan", intent_id=k + 1, t_hit=t + 0.3, ball_id=k + 1,
                       p_hit=(0.3, -1.2, 0.3)))  # fmt: skip
        q = (1.0, -0.5, 1.4, 1.2, 1.4, 0.2, 0.4)
        put(ArmState(t=t, q=q, dq=(0.0,) * 7, drive_states=("x",) * 7, command_seq=k + 1,
                     command_t_capture=t - 0.02, command_applied_t=t))  # fmt: skip
        if k < 2:
            put(SimEvent(t=t + 0.3, kind="robot_hit", rally=k + 1, returns=1, ball_id=k + 1), 0.3)
            put(SimEvent(t=t, kind="landed", rally=k + 1, returns=1, ball_id=k + 1, p=(0.05 * k, 0.85, 0.0),
                         on_opponent_half=True), 0.4)  # fmt: skip
        else:
            put(SimEvent(t=t, kind="robot_miss", rally=3, returns=0, ball_id=3, detail="the ball passed the robot"))
        put(FsmState(t=t, state="recovery", previous="striking", reason="follow-through"), 0.2)
        put(FsmState(t=t, state="waiting", previous="recovery", reason="rested"), 0.3)
        for service, busy in (("capture", 0.4), ("arm", 0.8)):
            counters = {"sent": 10 * k} | ({"cpu_ms": int(1000 * busy * (t - 100.0) / scale)} if cpu else {})
            put(Heartbeat(service=service, t=t, state="running", counters=counters))
    w.close()
    return w.path


class Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.images: list[str] = []
        self.refs: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a["src"])
        self.refs += [v for k, v in attrs if k in ("href", "src") and not str(v).startswith("data:")]


def test_the_report_is_one_page_whose_figures_are_inline_pngs_with_the_sessions_figures(cfg, tmp_path):
    page = write_report([session(tmp_path / "s.mcap", cpu=True)], tmp_path / "out", cfg)
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["s-report.html"]
    text = page.read_text()
    parsed = Page()
    parsed.feed(text)
    assert parsed.refs == []  # no external asset of any kind
    assert len(parsed.images) == 6  # landings, error, latency, timeline, outcomes, CPU
    for src in parsed.images:
        png = base64.b64decode(src.removeprefix("data:image/png;base64,"))
        assert matplotlib.image.imread(io.BytesIO(png), format="png").shape[0] > 100  # decodes as a picture
    assert "3" in text and "2 (66.7 %)" in text  # incoming, returned
    assert "the ball passed the robot" in text and "CPU per process: not recorded" not in text


def test_the_report_reads_cpu_from_heartbeats_in_wall_time_and_says_when_it_is_not_recorded(cfg, tmp_path):
    messages, meta = read_complete(session(tmp_path / "s.mcap", cpu=True, scale=0.5), "x")
    rep = build(messages, float(meta["time_scale"]))
    assert rep.cpu_percent == pytest.approx({"capture": 40.0, "arm": 80.0}, abs=0.5)
    assert [s for _, s in rep.transitions[:3]] == ["waiting", "tracking", "striking"]
    assert rep.lost == {"the ball passed the robot": 1} and rep.time_scale == 0.5
    page = write_report([session(tmp_path / "n.mcap", cpu=False)], tmp_path / "out", cfg)
    assert 'CPU per process: not recorded (no heartbeat of this recording carries "cpu_ms")' in page.read_text()


def test_the_report_renders_in_headless_chromium_with_no_script_error_and_no_broken_image(cfg, tmp_path):
    if report_check.chromium() is None and not REQUIRED:
        pytest.skip("chromium is not installed: `make report-check` installs it (apt) and runs this check")
    page = write_report([session(tmp_path / "s.mcap", cpu=True)], tmp_path / "out", cfg)
    shot = Path(os.environ.get("REPORT_SCREENSHOT", tmp_path / "report.png"))
    shot.parent.mkdir(parents=True, exist_ok=True)
    result = report_check.check(page, shot)
    assert result.ok, result.line()
    assert result.check == "ok 6" and shot.stat().st_size > 10_000
    broken = tmp_path / "broken.html"  # the check fails on what it is there to catch
    bad = re.sub(r"base64,[A-Za-z0-9+/=]{100}", "base64,AAAA", page.read_text(), count=1)
    broken.write_text(bad.replace("</body>", "<script>undefined_function();</script></body>"))
    failed = report_check.check(broken)
    assert not failed.ok and failed.check == "broken-images 1" and failed.js_errors == 1
