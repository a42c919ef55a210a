"""A session's report: one self-contained HTML page (no server, no external assets, images inline).

What a person looks at after a session: the summary's figures, the landing points against the
target and the region (the paper's Fig. 7), the landing error over the returns (learning
converging, or not), the frame-to-setpoint latency by path, the state machine's timeline, the
balls returned and why the others were lost, and CPU per process where the heartbeats carry it
(a counter `cpu_ms`: the process's CPU time so far [ms]; else the page says "not recorded").

The page carries a few lines of script that mark it once loaded (`data-check` on <html>: "ok N"
with N images decoded, or "broken-images K"; `data-js-errors`: the count of script errors) and
show a banner if an image did not decode: `tools/report_check.py` reads them in headless Chromium.
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field

from ttbot.bus.messages import FsmState, Heartbeat, SimEvent
from ttbot.record import figures
from ttbot.record.session import Recorded
from ttbot.record.summary import SessionSummary, summarise

CPU_COUNTER = "cpu_ms"  # a process's CPU time so far [ms], in its heartbeats
# what the summary and the page read (not the true ball, the tracks, the requests: a third of a session's
# messages, and the tracks the most costly to decode)
TOPICS = frozenset(
    {"plan.reply", "ball.observation", "ball.prediction", "arm.command", "arm.state", "sys.heartbeat", "sim.event",
     "fsm.state"}
)  # fmt: skip


@dataclass
class Report:
    """What the page shows; times are seconds since the session's first message (simulated ones
    when the session ran slowed: time_scale)."""

    summary: SessionSummary
    duration_s: float
    time_scale: float
    transitions: list[tuple[float, str]] = field(default_factory=list)
    lost: dict[str, int] = field(default_factory=dict)  # why balls were not returned
    cpu_percent: dict[str, float] = field(default_factory=dict)  # per process, of one core; empty: not recorded
    fault: str = ""  # the last transition to the fsm's fault state, with its reason


def build(messages: list[Recorded], time_scale: float) -> Report:
    """The report of a recording's messages (in log-time order)."""
    t0 = messages[0].log_time_s if messages else 0.0
    t_end = messages[-1].log_time_s - t0 if messages else 0.0
    summary = summarise(r.msg for r in messages)
    out = Report(summary, t_end, time_scale)
    beats: dict[str, list[Heartbeat]] = {}
    off_half = 0
    for r in messages:
        msg = r.msg
        if isinstance(msg, FsmState):
            out.transitions.append((r.log_time_s - t0, msg.state))
            if msg.state == "fault":
                out.fault = msg.reason
        elif isinstance(msg, Heartbeat):
            beats.setdefault(msg.service, []).append(msg)
        elif isinstance(msg, SimEvent) and msg.kind == "landed" and not msg.on_opponent_half:
            off_half += 1
    if out.transitions and out.transitions[0][0] > 0:
        out.transitions.insert(0, (0.0, "waiting"))  # the state machine starts waiting
    out.lost = dict(sorted(summary.misses.items(), key=lambda kv: -kv[1]))
    if off_half:
        out.lost["returned off the opponent's half"] = off_half
    unaccounted = summary.incoming - summary.returned - sum(out.lost.values())
    if unaccounted > 0:
        out.lost["no outcome recorded (in play at the end)"] = unaccounted
    out.cpu_percent = cpu_per_process(beats, time_scale)
    return out


def cpu_per_process(beats: dict[str, list[Heartbeat]], time_scale: float) -> dict[str, float]:
    """Mean CPU [% of one core] of each process whose heartbeats carry CPU_COUNTER, from its first
    to its last heartbeat (their times are simulated: a wall second is time_scale of them)."""
    out = {}
    for service, hb in sorted(beats.items()):
        have = [b for b in hb if CPU_COUNTER in b.counters]
        if len(have) < 2 or have[-1].t <= have[0].t:
            continue
        wall_s = (have[-1].t - have[0].t) / time_scale
        out[service] = 100.0 * (have[-1].counters[CPU_COUNTER] - have[0].counters[CPU_COUNTER]) / 1000.0 / wall_s
    return out


def figures_of(report: Report, table: dict) -> dict[str, bytes]:
    """The page's figures; table: the landing figure's table geometry (region_xy, comfort_xy, table_wl_m)."""
    s = report.summary
    out = {
        "landings": figures.landings(s.landings, title=f"{s.returned}/{s.incoming} returned", **table),
        "landing_error": figures.landing_error(s.landing_errors_m),
        "latency": figures.latency(s.latencies_s, s.latency_causes),
        "timeline": figures.timeline(report.transitions, report.duration_s),
        "outcomes": figures.outcomes(s.returned, report.lost),
    }
    if report.cpu_percent:
        out["cpu"] = figures.cpu(report.cpu_percent)
    return out


CHECK_SCRIPT = """
window.__errors = 0;
window.addEventListener("error", function () {  // script errors (an image's error does not bubble here)
  window.__errors += 1;
  document.documentElement.setAttribute("data-js-errors", String(window.__errors));
});
window.addEventListener("load", function () {
  var imgs = Array.prototype.slice.call(document.images);
  var broken = imgs.filter(function (i) { return !i.complete || i.naturalWidth === 0; });
  document.documentElement.setAttribute("data-check", broken.length ? "broken-images " + broken.length
                                                                     : "ok " + imgs.length);
  document.documentElement.setAttribute("data-js-errors", String(window.__errors));
  if (broken.length) { document.getElementById("broken").hidden = false; }
});
"""

STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 980px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.15em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; } td, th { padding: 2px 10px; text-align: left; }
td.n { text-align: right; font-variant-numeric: tabular-nums; }
img { max-width: 100%; } .note { color: #666; font-size: 0.9em; }
#broken { background: #fdd; padding: 0.5em; }
.fault { background: #fee; padding: 0.5em; }
"""


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def page(report: Report, pngs: dict[str, bytes], title: str, recordings: list[str]) -> str:
    """The HTML page."""
    d = report.summary.as_dict()
    e = html.escape
    err = d["landing_error_mean"]
    rows = [
        ("balls incoming", f"{d['incoming']}"),
        ("returned onto the opponent's half", f"{d['returned']} ({100 * d['return_rate']:.1f} %)"),
        ("landing error to the target", "-" if err is None else f"{100 * err:.1f} cm mean, "
                                                               f"{100 * d['landing_error_std']:.1f} cm std"),
        ("rallies, longest", f"{d['rallies']}, {d['longest_rally']} returns"),
        ("points won, lost", f"{d['points_won']}, {d['points_lost']}"),
        ("frame to setpoint", f"p50 {_ms(d['latency_ms']['p50'])} ms, p99 {_ms(d['latency_ms']['p99'])} ms "
                              f"({d['latency_ms']['n']} setpoint changes)"),
        ("duration", f"{report.duration_s:.1f} s" + (f" (simulated, slowed to {report.time_scale:g} of real time)"
                                                    if report.time_scale != 1.0 else "")),
    ]  # fmt: skip
    by_cause = "".join(
        f"<tr><td>{e(c)}</td><td class=n>{_ms(v['p50'])}</td><td class=n>{_ms(v['p99'])}</td><td class=n>{v['n']}</td>"
        "</tr>"
        for c, v in d["latency_ms_by_cause"].items()
    )
    lost = "".join(f"<tr><td>{e(k)}</td><td class=n>{v}</td></tr>" for k, v in report.lost.items())
    cpu = (
        _img(pngs["cpu"], "CPU per process")
        if "cpu" in pngs
        else f'<p>CPU per process: not recorded (no heartbeat of this recording carries "{CPU_COUNTER}").</p>'
    )
    fault = f'<p class="fault">The state machine ended in fault: {e(report.fault)}</p>' if report.fault else ""
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{e(title)}</title>
<style>{STYLE}</style>
<script>{CHECK_SCRIPT}</script>
</head>
<body>
<h1>{e(title)}</h1>
<p id="broken" hidden>Some figures of this page did not load.</p>
<p class="note">From {", ".join(e(r) for r in recordings)}.</p>
{fault}
<table>{"".join(f"<tr><th>{e(k)}</th><td>{e(v)}</td></tr>" for k, v in rows)}</table>
<h2>Landing points and targets</h2>
<p class="note">Each return's true landing point (colour: its order) and its target (red x), joined by a grey
line; the landing region and P_OO, the opponent's most comfortable point (the paper's Fig. 7).</p>
{_img(pngs["landings"], "landing points against the target and the region")}
<h2>Landing error over the session</h2>
{_img(pngs["landing_error"], "landing error of each return")}
<h2>Frame capture to arm setpoint</h2>
<table><tr><th>path</th><th>p50 [ms]</th><th>p99 [ms]</th><th>n</th></tr>{by_cause}</table>
{_img(pngs["latency"], "latency histogram by path")}
<h2>State machine</h2>
{_img(pngs["timeline"], "the state machine's timeline")}
<h2>Balls returned, and why the others were lost</h2>
<table><tr><td>returned</td><td class=n>{d["returned"]}</td></tr>{lost}</table>
{_img(pngs["outcomes"], "balls returned and lost by reason")}
<h2>CPU per process</h2>
{cpu}
</body>
</html>
"""
