"""A recording made before arm.command became a strike intent (recording set version 1: the fsm's
strokes as sampled knots) is read as it was: every message decodes, the summary measures a return
against the plan the old stroke carried, and the offline replay runs on it."""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path

import msgpack
import numpy as np
import pytest
from mcap.writer import Writer

from tests.tracking.test_watch import observations
from ttbot.bus.legacy import ArmTrajectoryV1
from ttbot.bus.messages import ArmState, BallObservation, FsmState, Message, PlanReply, SimEvent
from ttbot.bus.wire import encode
from ttbot.physics.model import BallState
from ttbot.record.session import SessionReader
from ttbot.record.summary import summarise
from ttbot.settings import Config
from ttbot.tools.cli import main
from ttbot.tools.replay_cmd import offline

T0 = 100.0  # the old session's clock at the first ball [s]
T_HIT = T0 + 0.5  # when the old stroke met the ball [s]
# fields a version-1 recorder did not write: they came with the intents (their defaults stand in)
NEWER_FIELDS = {
    "arm.state": {"intent_id", "intent_refused", "stroke", "stroke_t_hit", "stroke_t_end", "reach_m", "reach_s"},
    "fsm.state": {"plan_id"},
}


def v1_body(msg: Message) -> bytes:
    """The msgpack body a version-1 publisher sent: `_v` 1, `_topic`, and only the fields it had."""
    body = msgpack.unpackb(encode(msg)[1], raw=False)
    assert body["_v"] == 1  # every topic was version 1 then, arm.command's knots too
    for key in NEWER_FIELDS.get(msg.topic, ()):
        del body[key]
    return msgpack.packb(body, use_bin_type=True)


def v1_schema(msg: Message) -> tuple[str, bytes]:
    """The channel's schema as the version-1 recorder named it (arm.command's class was ArmCommand)."""
    name = "ArmCommand" if isinstance(msg, ArmTrajectoryV1) else type(msg).__name__
    newer = NEWER_FIELDS.get(msg.topic, set())
    properties = {f.name: {"description": str(f.type)} for f in fields(msg) if f.name not in newer}
    return name, json.dumps({"title": name, "type": "object", "properties": properties}).encode()


def write_v1(path: Path, messages: list[tuple[float, Message]]) -> None:
    """An MCAP file as the version-1 recorder wrote it: profile and metadata "ttbot" (schema
    version 1), one msgpack channel per topic with a JSON schema, the bodies as they travelled."""
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=4096)
        w.start(profile="ttbot", library="ttbot")
        w.add_metadata("ttbot", {"schema_version": "1", "time_scale": repr(1.0)})
        channels: dict[str, int] = {}
        for log_time, msg in messages:
            if msg.topic not in channels:
                name, schema = v1_schema(msg)
                schema_id = w.register_schema(name, "jsonschema", schema)
                channels[msg.topic] = w.register_channel(msg.topic, "msgpack", schema_id)
            t_ns = int(log_time * 1e9)
            w.add_message(channels[msg.topic], log_time=t_ns, data=v1_body(msg), publish_time=t_ns, sequence=msg.seq)
        w.finish()


def old_session(cfg: Config) -> list[tuple[float, Message]]:
    """One incoming ball and its return seen by the cameras; the old fsm plans twice and strikes with the first
    plan's stroke (knots), the refined plan 2 is not played; the return lands 0.1 m from plan 1's
    target (0.41 m from plan 2's); the arm reports its state every 4 ms, then recovers."""
    q_wait = tuple(float(x) for x in np.radians(cfg.arm.waiting_deg))
    incoming = BallState(T0, np.array([0.2, 1.2, 0.3]), np.array([0.0, -5.0, 1.2]), np.zeros(3))
    returned = BallState(T_HIT, np.array([0.2, -1.2, 0.35]), np.array([-0.3, 4.0, 1.6]), np.zeros(3))
    seen = observations(incoming, cfg.physics, T0 + 0.45) + observations(returned, cfg.physics, T_HIT + 0.55, seed=1)
    timeline: list[tuple[float, Message]] = [(o.t, o) for o in seen]
    knots = 100  # the old fsm's stroke: 0.4 s at 250 Hz
    times = tuple(T_HIT - 0.3 + 0.004 * k for k in range(knots))
    stroke = ArmTrajectoryV1(seq=1, src="fsm", kind="strike", cause="plan", t_hit=T_HIT, ball_id=1, plan_id=1,
                             p_hit=(0.2, -1.2, 0.35), times=times, q=q_wait * knots, t_capture=T0 + 0.1)  # fmt: skip
    recover = ArmTrajectoryV1(seq=2, src="fsm", kind="recover", cause="recovery", t_hit=0.0,
                              times=(T_HIT + 0.2, T_HIT + 0.6), q=q_wait * 2, t_capture=T_HIT + 0.2)  # fmt: skip
    timeline += [
        (T0 + 0.05, FsmState(seq=1, t=T0 + 0.05, state="tracking", previous="waiting", reason="ball seen")),
        (T0 + 0.11, PlanReply(seq=1, request_id=1, ok=True, p_target=(0.0, 0.8, 0.0), t_hit=T_HIT, t_capture=T0 + 0.1)),
        (T0 + 0.12, stroke),
        (T0 + 0.12, FsmState(seq=2, t=T0 + 0.12, state="striking", previous="tracking", reason="plan")),
        (T0 + 0.2, PlanReply(seq=2, request_id=2, ok=True, p_target=(0.4, 1.0, 0.0), t_hit=T_HIT, t_capture=T0 + 0.2)),
        (T_HIT, SimEvent(seq=1, t=T_HIT, kind="robot_hit", rally=1, returns=1, ball_id=1)),
        (T_HIT + 0.2, recover),
        (T_HIT + 0.2, FsmState(seq=3, t=T_HIT + 0.2, state="recovery", previous="striking", reason="follow-through")),
    ]
    landed = SimEvent(seq=2, t=T_HIT + 0.6, kind="landed", rally=1, returns=1, ball_id=1, p=(0.0, 0.9, 0.02),
                      on_opponent_half=True)  # fmt: skip
    timeline.append((landed.t, landed))
    for k in range(300):  # the arm: the stroke in force from its first knot, then the recovery
        t = T0 + 0.004 * (k + 1)
        seq = 0 if t < times[0] else (1 if t < T_HIT + 0.2 else 2)
        applied = {0: 0.0, 1: times[0], 2: T_HIT + 0.2}[seq]
        captured = {0: 0.0, 1: T0 + 0.1, 2: T_HIT + 0.2}[seq]
        state = ArmState(seq=k + 1, src="arm", t=t, q=q_wait, dq=(0.0,) * 7, drive_states=("operation_enabled",) * 7,
                         command_seq=seq, command_t_capture=captured, command_applied_t=applied, t_sent=t)  # fmt: skip
        timeline.append((t, state))
    timeline.sort(key=lambda item: item[0])
    return timeline


@pytest.fixture
def recording(cfg, tmp_path) -> tuple[Path, list[tuple[float, Message]]]:
    session = old_session(cfg)
    path = tmp_path / "old.mcap"
    write_v1(path, session)
    return path, session


def test_every_message_of_a_version_1_recording_decodes_and_its_strokes_as_the_knots_they_were(recording):
    path, written = recording
    reader = SessionReader(path)
    got = list(reader)
    assert not reader.truncated and not reader.decoder.dropped and reader.metadata["schema_version"] == "1"
    assert [r.log_time_s for r in got] == pytest.approx([t for t, _ in written], abs=1e-9)
    assert [r.msg for r in got] == [m for _, m in written]  # the newer fields at their defaults
    strokes = [r.msg for r in got if r.msg.topic == "arm.command"]
    assert [type(m) for m in strokes] == [ArmTrajectoryV1, ArmTrajectoryV1]
    assert [m.kind for m in strokes] == ["strike", "recover"] and len(strokes[0].times) == 100
    assert len(strokes[0].q) == 7 * 100 and strokes[0].plan_id == 1
    states = [r.msg for r in got if isinstance(r.msg, ArmState)]
    assert len(states) == 300 and all(s.intent_id == 0 and s.stroke == "" for s in states)


def test_the_summary_of_a_version_1_recording_measures_the_return_against_the_plan_its_old_stroke_carried(recording):
    path, _ = recording
    s = summarise(r.msg for r in SessionReader(path))
    assert s.returned == 1 and s.landing_errors_m == pytest.approx([0.1])  # plan 1's target, not plan 2's (0.41)
    d = s.as_dict()
    assert d["strokes_per_ball"] == {"median": 1.0, "max": 1, "balls": 1}  # the recovery is no stroke
    assert d["latency_ms_by_cause"]["plan"]["n"] == 1 and d["latency_ms_by_cause"]["recovery"]["n"] == 1


def test_the_offline_replay_runs_on_a_version_1_recording(cfg, recording, capsys):
    """`ttbot replay --offline` on it: in-process and from the command line, without an error."""
    path, written = recording
    messages = [r.msg for r in SessionReader(path)]
    result = offline(messages, cfg)
    seen = sum(isinstance(m, BallObservation) for _, m in written)
    assert result["observations"] == seen and result["predictions"] > 0
    assert result["recorded_plans"] == 2 and result["recorded_transitions"] == 3
    # the replayed fsm plans, strikes and recovers on the old arm's states (no intents answered in them)
    assert result["plans"] >= 1 and result["transitions"] >= 3
    assert "recovery" not in {state for _, state in result["transition_differences"]["only_recorded"]}
    assert main(["replay", str(path), "--offline", "--json"]) == 0
    out = capsys.readouterr()
    line = json.loads(out.out.strip().splitlines()[-1])
    assert line["observations"] == seen and not line["truncated_recording"] and out.err == ""
