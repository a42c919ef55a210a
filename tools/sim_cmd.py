"""`ttbot sim`: the whole system in real time on the built-in physics stub, then its summary.

Every service runs as its own process (tools/supervisor.py) on a private runtime folder, the
arm on simulated CiA 402 drives over the virtual CAN bus, the cameras rendered by the capture
process from the stub's true ball. When the stub has played N rallies the processes are
stopped and the session's MCAP recording is summarised (app/record/summary.py): balls
incoming and returned, landing error, points, the longest rally and the latency from a
frame's capture to the arm's new setpoint. A PNG plots the landing points.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import tempfile
import time
from pathlib import Path

import zmq

from ttbot.arm.servo_link import IN_PROCESS
from ttbot.bus.messages import Heartbeat, SimEvent
from ttbot.config import config_dir
from ttbot.errors import TtbotError
from ttbot.record import figures
from ttbot.record.session import RecordingError, SessionReader, session_files
from ttbot.record.summary import DRIFT_N, HIT_NEAR_S, SILENT_S, SessionSummary, summarise
from ttbot.services.registry import DEVICES, NICE, ROBOT, realtime
from ttbot.services.transport import Subscriber, endpoint, operator_security
from ttbot.settings import Config, load_config
from ttbot.tools.args import overlays
from ttbot.tools.proc_cpu import CpuMeter
from ttbot.tools.report_cmd import table_geometry
from ttbot.tools.service_cmd import config_argv, session_keys
from ttbot.tools.supervisor import Supervisor

START_TIMEOUT_S = 60.0
PROGRESS_EVERY = 50  # returns: a long rally says how far it got
EMULATED = ("ca", "cb", "cc", "cd")  # the cameras --cameras pylon puts on pylon's emulated ones
STAND_INS = ("sim", "drives")  # processes that stand in for the world and the drives (plus the rendering)
BEHIND_WARN = 0.01  # skipped frames or stale arm states beyond this share: the host is too slow for the clock
RALLIES = 5  # rallies played when neither --rallies nor sim.rally.rallies gives a number (0 there: forever)


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("sim", parents=[common], help="run the whole robot on the built-in physics stub")
    p.add_argument(
        "--rallies", type=int, default=None, help=f"rallies to play (default: sim.rally.rallies, else {RALLIES})"
    )
    p.add_argument(
        "--max-rally",
        type=int,
        default=None,
        help="a rally ends after this many returns (default: sim.rally.max_rally)",
    )
    p.add_argument("--mode", choices=["cooperative", "competitive"], help="mode overlay")
    p.add_argument(
        "--time-scale",
        type=float,
        default=None,
        help="simulated seconds per wall second, at most 1: below 1 the whole simulation runs that much "
        "slower, for a host too slow to run it in real time (default: clock.scale, 1)",
    )
    p.add_argument(
        "--cameras",
        choices=["rendered", "pylon"],
        default="rendered",
        help="rendered: the stub's cameras drawn in the capture (default); pylon: four of pylon's emulated "
        "cameras show the stub's ball through the SDK (config/scenarios/emulated-cameras.toml)",
    )
    p.add_argument("--json", action="store_true", help="one JSON object on the last line")
    p.add_argument("--out", default=None, help="folder for the recording, logs and plot (default data_dir/sessions)")
    p.add_argument(
        "--keep-memory",
        action="store_true",
        help="learn on from the configured learning memory (default: a fresh memory for this session)",
    )
    return {"sim": run}


def _config_argv(args: argparse.Namespace, extra: list[str]) -> list[str]:
    return config_argv(args) + [a for s in extra for a in ("--set", s)]


def rally_counts(args: argparse.Namespace, cfg: Config) -> tuple[int, int]:
    """The session's rallies and returns per rally: the options, else sim.rally's; its rallies 0
    (forever) plays RALLIES, so that a `ttbot sim` ends by itself."""
    if (args.rallies is not None and args.rallies < 1) or (args.max_rally is not None and args.max_rally < 1):
        raise TtbotError("--rallies and --max-rally must be at least 1")
    return args.rallies or cfg.sim.rally.rallies or RALLIES, args.max_rally or cfg.sim.rally.max_rally


def session_settings(args: argparse.Namespace, cfg: Config, recording: Path, runtime: Path) -> list[str]:
    """The --set values the session's processes get after the command line's own: the rally counts,
    the recording, the private runtime folder, the simulated drives and the clock's epoch."""
    rallies, max_rally = rally_counts(args, cfg)
    return [
        f"sim.rally.rallies={rallies}",
        f"sim.rally.max_rally={max_rally}",
        f'recorder.file="{recording}"',
        f'bus.runtime_dir="{runtime}"',
        "can.simulated=true",
        f"clock.epoch_s={time.time()!r}",  # every process slows from the same instant
    ]


def _interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def run(args: argparse.Namespace, cfg: Config) -> int:
    rallies, max_rally = rally_counts(args, cfg)
    if args.time_scale is not None and not 0.0 < args.time_scale <= 1.0:
        raise TtbotError(f"--time-scale must be in (0, 1], not {args.time_scale}")
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out_dir = Path(args.out) if args.out else Path(cfg.paths.data_dir) / cfg.recorder.folder
    out_dir.mkdir(parents=True, exist_ok=True)
    recording = out_dir / f"sim-{stamp}.mcap"
    runtime = Path(tempfile.mkdtemp(prefix="ttbot-sim-"))
    extra = session_settings(args, cfg, recording, runtime)
    if args.time_scale is not None:
        extra.append(f"clock.scale={args.time_scale!r}")
    if args.cameras == "pylon":
        os.environ.setdefault("PYLON_CAMEMU", str(len(EMULATED)))  # read when pylon loads, in the capture process
        args.config = [str(config_dir() / "scenarios" / "emulated-cameras.toml"), *args.config]
        frames = out_dir / f"sim-{stamp}-frames"
        extra += [f'cameras.{n}.device.image_folder="{frames / n}"' for n in EMULATED]
    if not args.keep_memory:  # a session learns from nothing unless told: its outcome does not depend on earlier runs
        extra.append(f'paths.data_dir="{out_dir / f"sim-{stamp}-data"}"')
    cfg = load_config(overlays(args), [*args.set, *extra])
    session_keys(cfg)  # CURVE keys of this session, in its private runtime folder
    sup = Supervisor(
        [*DEVICES, *ROBOT, "sim"],
        _config_argv(args, extra),
        log_dir=out_dir / f"sim-{stamp}-logs",
        nice=NICE,
        realtime=realtime(cfg.can.simulated and cfg.can.interface in IN_PROCESS),
        fork_server=True,
    )
    ctx = zmq.Context()
    operator = operator_security(cfg.bus)
    sub = Subscriber(
        ctx,
        [endpoint(e, cfg.bus) for e in cfg.bus.endpoints.values()],
        ["sys.heartbeat", "sim.event"],
        1000,
        security=operator,
    )
    say = (lambda *_: None) if args.json else (lambda line: print(line, flush=True))
    done, problems = False, []
    signal.signal(signal.SIGTERM, _interrupt)  # a kill stops the session's processes too, as Ctrl-C does
    signal.signal(signal.SIGHUP, _interrupt)
    meter, cpu, render = CpuMeter(), {}, []
    try:
        sup.start([*DEVICES, *ROBOT])
        running = wait_running(sub, sup, {*DEVICES, *ROBOT}, START_TIMEOUT_S)
        if running != {*DEVICES, *ROBOT}:
            problems.append(f"not running after {START_TIMEOUT_S:.0f} s: {sorted({*DEVICES, *ROBOT} - running)}")
        else:
            sup.start(["sim"])
            # the CPU is measured over the rallies: from when the stub runs, not over its start-up
            # (it builds its pool of reachable serves first: about 10 s of one core)
            if "sim" not in wait_running(sub, sup, {"sim"}, START_TIMEOUT_S):
                problems.append(f"the physics stub was not running after {START_TIMEOUT_S:.0f} s")
            pids = {name: c.proc.pid for name, c in sup.children.items() if c.proc is not None}
            meter.start(pids, time.monotonic())
            slowed = f", slowed to {cfg.clock.scale:g} of real time" if cfg.clock.scale != 1.0 else ""
            say(f"ttbot sim: {rallies} rallies of at most {max_rally} returns, {cfg.mode.name} mode{slowed}")
            done = _play(sub, sup, rallies, max_rally, cfg.clock.scale, say, problems, render)
            cpu = meter.shares(
                {name: c.proc.pid for name, c in sup.children.items() if c.proc is not None}, time.monotonic()
            )
    finally:
        sub.close()
        operator.close()
        ctx.term()
        sup.stop()
    summary, files = _summarise_recordings(recording, problems)
    result = summary.as_dict() | {
        "mode": cfg.mode.name,
        "time_scale": cfg.clock.scale,  # times in the summary are simulated seconds
        "recording": str(recording),
        "recordings": [str(f) for f in files],  # the recorder's restarts each wrote a file of their own
        "completed": done,
    }
    if cpu:
        result["cpu"] = cpu_summary(cpu, render, cfg.clock.scale)
    result["plot"] = write_plot(summary, cfg, out_dir / f"sim-{stamp}-landings.png", problems)
    if problems:
        result["problems"] = problems
    if args.json:
        print(json.dumps(result))
    else:
        _print(result)
    return 0 if done else 1


def _summarise_recordings(recording: Path, problems: list[str]) -> tuple[SessionSummary, list[Path]]:
    """The summary over every file the session's recorder wrote (one per run of it); what could
    not be read goes into problems: a missing recording (the recorder never ran), a cut-off one."""
    files = session_files(recording)
    if not files:
        problems.append(f"no recording: the recorder wrote no {recording.name}")
    elif len(files) > 1:
        problems.append(f"the recorder restarted: the session is in {len(files)} files")
    messages = []
    for path in files:
        reader = SessionReader(path)
        try:
            messages += [r.msg for r in reader]
        except RecordingError as err:
            problems.append(str(err))
        if reader.truncated:
            problems.append(f"{path.name} is cut off ({reader.detail}): its last chunk is lost")
    return summarise(messages), files


def wait_running(sub: Subscriber, sup: Supervisor, names: set[str], timeout_s: float) -> set[str]:
    """Which of `names` said "running" in a heartbeat before timeout_s [s]; returns as soon as all of
    them did (the other services' heartbeats do not count: the CPU window starts at the return)."""
    running: set[str] = set()
    deadline = time.monotonic() + timeout_s
    while running != names and time.monotonic() < deadline:
        sup.poll()
        if sub.socket.poll(100):
            for msg in sub.receive():
                if isinstance(msg, Heartbeat) and msg.state == "running" and msg.service in names:
                    running.add(msg.service)
    return running


def _play(
    sub: Subscriber, sup: Supervisor, rallies: int, max_rally: int, scale: float, say, problems: list[str], render: list
) -> bool:
    """Until the stub says done; `render` gets (t, render_cpu_ms) of the capture's first and last heartbeats."""
    # a generous wall-clock limit: a rally exchange takes ~1.5 s of simulated time
    deadline = time.monotonic() + 120.0 + rallies * (3.0 + 2.5 * max_rally) / scale
    while time.monotonic() < deadline:
        for line in sup.poll():
            problems.append(line)
            say(f"ttbot sim: {line}")
        if not sub.socket.poll(200):
            continue
        for msg in sub.receive():
            if isinstance(msg, Heartbeat) and msg.service == "capture" and "render_cpu_ms" in msg.counters:
                render[1:] = [(msg.t, msg.counters["render_cpu_ms"])]
                render[:1] = render[:1] or render[1:]
            if not isinstance(msg, SimEvent):
                continue
            if msg.kind == "done":
                return True
            if msg.kind == "rally_end":
                say(f"rally {msg.rally}: {msg.returns} returns")
            elif msg.kind == "opponent_return" and msg.returns % PROGRESS_EVERY == 0:
                say(f"rally {msg.rally}: {msg.returns} returns so far")
    problems.append("the session did not finish in time")
    return False


def cpu_summary(shares: dict[str, float | None], render: list, scale: float = 1.0) -> dict:
    """The processes' CPU over the rallies (share of one core each, from /proc), their total, and
    the robot's own: without the stand-ins (the stub, the simulated drives, the cameras' rendering
    inside the capture process, from its heartbeats' render_cpu_ms). The heartbeats' times are
    the session's clock: at time scale `scale` a simulated second is 1 / scale wall seconds."""
    rendering = 0.0
    if len(render) == 2 and render[1][0] > render[0][0]:
        wall_s = (render[1][0] - render[0][0]) / scale
        rendering = (render[1][1] - render[0][1]) / 1000.0 / wall_s
    robot = sum(v for k, v in shares.items() if v is not None and k not in STAND_INS) - rendering
    return {
        "processes": {
            k: (None if v is None else round(v, 4)) for k, v in sorted(shares.items(), key=lambda kv: -(kv[1] or 0))
        },
        "total": round(sum(v for v in shares.values() if v is not None), 4),
        "rendering": round(rendering, 4),
        "robot": round(robot, 4),
        "cores": os.cpu_count(),
    }


def _print(r: dict) -> None:
    lat = r["latency_ms"]
    err = r["landing_error_mean"]
    print(
        f"incoming {r['incoming']}, returned {r['returned']} ({100 * r['return_rate']:.1f} %), "
        f"points won {r['points_won']} lost {r['points_lost']}, longest rally {r['longest_rally']}"
    )
    if err is not None:
        print(
            f"landing error to the target: mean {100 * err:.1f} cm, std {100 * r['landing_error_std']:.1f} cm, "
            f"p90 {100 * r['landing_error_p90']:.1f} cm, max {100 * r['landing_error_max']:.1f} cm"
        )
    if r["landing_error_first_last"]:
        first, last = r["landing_error_first_last"]
        print(f"  the first {DRIFT_N} returns' mean {100 * first:.1f} cm, the last {DRIFT_N}'s {100 * last:.1f} cm")
    if lat["n"]:
        print(
            f"latency frame capture -> arm setpoint: p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms "
            f"({lat['n']} setpoint changes)"
        )
        by = "; ".join(
            f"{cause} p50 {v['p50']:.2f} ms, p99 {v['p99']:.2f} ms ({v['n']})"
            for cause, v in r["latency_ms_by_cause"].items()
        )
        print(f"  by cause: {by}")
        stages = "; ".join(
            f"{k} p50 {v['p50']:.2f} ms, p99 {v['p99']:.2f} ms" for k, v in r["servo_correction_stages_ms"].items()
        )
        if stages:
            print(f"  servo corrections by stage: {stages}")
    strokes = r["strokes_per_ball"]
    if strokes["balls"]:
        print(f"strokes per ball: median {strokes['median']:g}, max {strokes['max']} ({strokes['balls']} balls)")
    if r["time_scale"] != 1.0:
        print(f"(times are simulated: the run was slowed to {r['time_scale']:g} of real time)")
    behind = r["behind_clock"]
    print(
        f"behind the clock: the capture skipped {100 * behind['camera_frames_skipped']:.1f} % of the camera "
        f"frames, {100 * behind['stale_arm_states']:.1f} % of the arm states had no new drive sample"
    )
    silent = r["servo_silent"]
    if silent["count"]:
        print(
            f"the servo was silent {silent['count']} times (no arm state for more than "
            f"{1000 * SILENT_S:.0f} ms, the longest {silent['longest_ms']:.0f} ms: the host or the arm's process "
            f"stood still), {silent['at_hits']} robot hits within {1000 * HIT_NEAR_S:.0f} ms of it"
        )
    if max(behind.values()) > BEHIND_WARN:
        print(
            "this host fell behind the session's clock: the figures above are the host's more than the "
            "pipeline's (--time-scale slows the simulation down for a diagnosis, README)"
        )
    if r["misses"]:
        print("robot lost points: " + ", ".join(f"{k} x{v}" for k, v in r["misses"].items()))
    if "cpu" in r:
        shares = ", ".join(
            f"{k} {'restarted' if v is None else f'{100 * v:.0f}'}" for k, v in r["cpu"]["processes"].items()
        )
        print(
            f"CPU over the rallies, % of one core: {shares}; "
            f"all {100 * r['cpu']['total']:.0f} of {100 * r['cpu']['cores']}; the robot's own (without the stub, "
            f"the simulated drives and the rendering {100 * r['cpu']['rendering']:.0f}) {100 * r['cpu']['robot']:.0f}"
        )
    for line in r.get("problems", []):
        print(f"problem: {line}")
    print(f"recording {', '.join(r['recordings']) or 'none'}; plot {r['plot'] or 'none'}")


def write_plot(summary: SessionSummary, cfg: Config, path: Path, problems: list[str]) -> str | None:
    """The landing plot's path, or None with one line in problems when it cannot be written (a full
    disk): the summary is printed all the same."""
    title = f"{summary.returned}/{summary.incoming} returned"
    try:
        path.write_bytes(figures.landings(summary.landings, title=title, **table_geometry(cfg)))
    except OSError as err:
        problems.append(f"the landing plot was not written: {path}: {err.strerror or err}")
        return None
    return str(path)
