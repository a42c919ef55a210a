"""`ttbot export`, `ttbot report`, `ttbot record recover`, `ttbot replay` on good and bad files:
a Foxglove-ready file the standard reader decodes whole, a recovered killed recording, and for
anything that is not a recording of this version one clear line and exit 2, never a traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from tests.record.test_report import session
from tests.record.test_session import BAD, killed_recording
from ttbot.tools.cli import main
from ttbot.viz.scene import JSON_TOPICS, SCENE_TOPICS


def test_export_writes_a_file_whose_every_message_the_standard_reader_decodes(tmp_path, capsys):
    src = session(tmp_path / "s.mcap", cpu=False)
    assert main(["export", str(src), "--out", str(tmp_path / "view.mcap"), "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    with open(tmp_path / "view.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary, profile = reader.get_summary(), reader.get_header().profile
        schemas = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        scene = [*SCENE_TOPICS, "/log"]
        decoded = [(ch.topic, m) for _, ch, _, m in reader.iter_decoded_messages(topics=scene)]
        rows = [(ch.topic, json.loads(m.data)) for _, ch, m in reader.iter_messages(topics=list(JSON_TOPICS))]
    assert summary.statistics.message_count == result["messages_out"] > 0
    assert profile == "ttbot"
    assert schemas["/scene/racket"].name == "foxglove.SceneUpdate" and schemas["/log"].name == "foxglove.Log"
    assert schemas["/fsm/state"].encoding == "jsonschema" and json.loads(schemas["/fsm/state"].data)["properties"]
    assert {t for t, _ in decoded} >= {"/scene/static", "/scene/racket", "/scene/landings", "/log"}
    landings = [r for t, r in rows if t == "/landing"]
    assert [round(r["error_m"], 3) for r in landings] == [0.05, 0.071]  # the session's two returns
    assert main(["export", str(src), "--out", str(tmp_path / "view.mcap")]) == 2  # never overwritten
    assert "exists already" in capsys.readouterr().err


def test_record_recover_makes_a_killed_recording_whole_for_export_and_report(tmp_path, capsys):
    killed = tmp_path / "killed.mcap"
    killed_recording(killed)
    assert main(["export", str(killed), "--out", str(tmp_path / "v.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cut off after" in err[0] and f"ttbot record recover {killed}" in err[0]
    assert main(["record", "recover", str(killed), "--json"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert r["out"] == str(tmp_path / "killed.recovered.mcap") and r["messages"] >= 2500 and not r["complete_source"]
    assert main(["export", r["out"], "--out", str(tmp_path / "v.mcap")]) == 0
    assert main(["report", r["out"], "--out", str(tmp_path / "rep")]) == 0


COMMANDS = {
    "export": lambda p, out: ["export", str(p), "--out", str(out / "x.mcap")],
    "report": lambda p, out: ["report", str(p), "--out", str(out / "rep")],
    "recover": lambda p, out: ["record", "recover", str(p), "--out", str(out / "r.mcap")],
    "replay": lambda p, out: ["replay", str(p), "--offline"],
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
@pytest.mark.parametrize("kind", sorted(BAD))
def test_a_file_that_is_no_recording_is_one_clear_line_and_exit_2(tmp_path, capsys, command, kind):
    make, says = BAD[kind]
    path = tmp_path / "bad.mcap"
    make(path)
    assert main(COMMANDS[command](path, tmp_path)) == 2
    out = capsys.readouterr()
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ttbot: error: ") and says in lines[0], out.err
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "r.mcap").exists()


def test_the_command_line_itself_prints_one_line_for_an_empty_file(tmp_path):
    empty = Path(tmp_path / "empty.mcap")
    empty.write_bytes(b"")
    run = subprocess.run(
        [sys.executable, "-m", "ttbot.tools.cli", "replay", str(empty)], capture_output=True, text=True
    )
    assert run.returncode == 2 and run.stderr == f"ttbot: error: {empty}: empty file, not a recording\n"
