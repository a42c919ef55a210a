"""What the memory learns from is checked; a memory it cannot use, read or write never stops the strategy."""

from __future__ import annotations

import logging
import sqlite3
from dataclasses import replace

import numpy as np
import pytest

from tests.strategy.test_memory import record
from ttbot.bus.messages import ArmCommand, BallLanding, BallPrediction, FsmState, PlanReply, PlanRequest
from ttbot.services.runtime import Harness
from ttbot.services.strategy import StrategyNode, record_bounds
from ttbot.settings import load_config
from ttbot.strategy.memory import COLUMNS, Memory

PREDICTION = BallPrediction(
    t=10.0,
    ball_id=3,
    t_hit=10.4,
    p_hit=(0.36, -1.2, 0.34),
    v_in=(0.3, -4.5, 1.2),
    w_in=(0.0, 0.0, 0.0),
    covariance=(0.0,) * 36,
)
GOOD_LANDING = (0.01, 0.76, 0.0)
POISON = (1e300, 1e300, 0.0)


@pytest.fixture
def cfg(tmp_path):
    return load_config(sets=[f'paths.data_dir="{tmp_path}"'])


def memory_file(cfg) -> str:
    return f"{cfg.paths.data_dir}/{cfg.strategy.learning.memory_file}"


def stroke(plan_id: int, t_hit: float) -> ArmCommand:
    """The fsm's stroke carrying plan plan_id (the strategy reads only which plan it carries)."""
    return ArmCommand(kind="strike", cause="plan", intent_id=plan_id, t_hit=t_hit, ball_id=3, plan_id=plan_id)


def play(harness: Harness, i: int, landing=GOOD_LANDING) -> PlanReply:
    """One return: a plan for a ball hit at 10.4 + i, its stroke, then its landing half a second later."""
    pred = replace(PREDICTION, t=10.0 + i, t_hit=10.4 + i)
    reply = harness.send(PlanRequest(request_id=i, prediction=pred, mode="cooperative"), 10.0 + i)[0]
    harness.send(stroke(i, 10.4 + i), 10.0 + i)
    harness.send(BallLanding(t=10.9 + i, ball_id=3, p=landing, on_table=True), 10.9 + i)
    return reply


def test_a_landing_is_learned_against_the_plan_the_stroke_carried(cfg):
    """The refined plan (2) was answered but its stroke not sent: the landing belongs to plan 1."""
    node = StrategyNode(cfg)
    h = Harness(node)
    first = replace(PREDICTION, t=10.0)
    refined = replace(PREDICTION, t=10.25, p_hit=(0.30, -1.2, 0.36))
    h.send(PlanRequest(request_id=1, prediction=first, mode="cooperative"), 10.0)
    h.send(stroke(1, 10.4), 10.0)
    assert h.send(PlanRequest(request_id=2, prediction=refined, mode="cooperative"), 10.25)[0].ok
    h.send(BallLanding(t=10.9, ball_id=3, p=GOOD_LANDING, on_table=True), 10.9)
    assert node.counters()["learned"] == 1
    assert node.learner.memory.column("p_x")[:, 0] == pytest.approx([0.36])  # plan 1's P_rein, not plan 2's 0.30
    h.send(BallLanding(t=11.0, ball_id=3, p=GOOD_LANDING, on_table=True), 11.0)
    assert node.counters()["unmatched"] == 1  # one landing per return
    node.close()


def test_a_landing_after_a_refused_refined_stroke_is_learned_against_the_stroke_in_force(cfg):
    """The refined plan's stroke was sent, the arm refused it (the fsm says so in fsm.state): the
    first plan's stroke met the ball, so the landing is plan 1's."""
    node = StrategyNode(cfg)
    h = Harness(node)
    h.send(PlanRequest(request_id=1, prediction=replace(PREDICTION, t=10.0), mode="cooperative"), 10.0)
    h.send(stroke(1, 10.4), 10.0)
    refined = replace(PREDICTION, t=10.25, p_hit=(0.30, -1.2, 0.36))
    assert h.send(PlanRequest(request_id=2, prediction=refined, mode="cooperative"), 10.25)[0].ok
    h.send(stroke(2, 10.4), 10.26)
    refusal = FsmState(
        t=10.27, state="striking", previous="striking", reason="new stroke refused by the arm: ...", plan_id=2,
        refused_plan_id=2,
    )  # fmt: skip
    h.send(refusal, 10.27)
    h.send(BallLanding(t=10.9, ball_id=3, p=GOOD_LANDING, on_table=True), 10.9)
    assert node.counters()["learned"] == 1 and node.counters()["refused_strokes"] == 1
    assert node.learner.memory.column("p_x")[:, 0] == pytest.approx([0.36])  # plan 1's P_rein, not plan 2's 0.30
    node.close()


def test_one_forged_landing_is_not_learned_and_every_plan_goes_on_also_after_a_restart(cfg):
    """Past the edge's checks (a landing from inside the process, or from an older version), the
    memory still refuses p = (1e300, 1e300): stored, it would make every plan fail."""
    node = StrategyNode(cfg)
    h = Harness(node)
    for i in range(1, 13):
        assert play(h, i).ok
    assert play(h, 20, POISON).ok
    assert node.counters()["not_learned"] == 1 and node.counters()["learned"] == 12
    for i in range(21, 25):
        assert play(h, i).ok
    node.close()
    again = Harness(StrategyNode(cfg))
    assert play(again, 30).ok
    assert again.node.counters()["memory"] == 17


@pytest.mark.parametrize(
    ("column", "value"),
    [("landed_x", 1e300), ("landed_y", -0.5), ("landed_y", 2.0), ("residual_y", 3.0), ("v_x", 1e200)],
)
def test_stored_records_it_cannot_use_are_skipped_counted_and_logged_once(cfg, caplog, column, value):
    """A memory written before these checks (or by hand) with a poisoned row plays on the rest."""
    path = memory_file(cfg)
    memory = Memory(path)
    for i in range(12):
        memory.add(record(i))
    memory.close()
    with sqlite3.connect(path) as db:
        row = [float(x) for x in record(99).row()]
        row[COLUMNS.index(column)] = value
        db.execute(f"INSERT INTO returns ({', '.join(COLUMNS)}) VALUES ({', '.join('?' * len(COLUMNS))})", row)
    with caplog.at_level(logging.WARNING, "ttbot.strategy.memory"):
        node = StrategyNode(cfg)
    assert node.counters()["memory_skipped"] == 1 and node.counters()["memory"] == 12
    assert [r.getMessage() for r in caplog.records] == [
        f"learning memory {path}: 1 stored records cannot be used, skipped"
    ]
    h = Harness(node)
    assert all(play(h, i).ok for i in range(1, 6))


def test_a_corrupt_memory_file_is_set_aside_and_the_strategy_plays_on_a_fresh_one(cfg, caplog):
    path = memory_file(cfg)
    Memory(path).close()
    with open(path, "wb") as fh:
        fh.write(b"\x00\xffnot a database" * 300)
    with caplog.at_level(logging.ERROR, "ttbot.strategy.memory"):
        node = StrategyNode(cfg)
    aside = node.learner.memory.set_aside
    assert aside.startswith(path + ".unreadable-")
    with open(aside, "rb") as fh:
        assert fh.read().startswith(b"\x00\xffnot a database")  # kept for a look
    (line,) = [r.getMessage() for r in caplog.records]
    assert line.startswith(f"learning memory {path} is unreadable (") and f"moved to {aside}" in line
    h = Harness(node)
    assert all(play(h, i).ok for i in range(1, 4))
    node.close()
    assert len(Memory(path)) == 3  # the fresh file keeps what it learned since


def test_a_damaged_memory_carries_its_readable_records_over(cfg):
    path = memory_file(cfg)
    memory = Memory(path)
    for i in range(600):
        memory.add(record(i))
    memory.close()
    with sqlite3.connect(path) as db:
        db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        pages = db.execute("PRAGMA page_count").fetchone()[0]
        page = db.execute("PRAGMA page_size").fetchone()[0]
    with open(path, "r+b") as fh:  # scribble over the last pages of the table
        fh.seek((pages - 3) * page)
        fh.write(b"\xa5" * 3 * page)
    again = Memory(path, record_bounds(load_config()))
    assert again.set_aside
    assert 0 < len(again) < 600
    assert np.all(again.column("t")[:, 0] == np.arange(len(again)))  # the first ones, in order
    again.close()
    assert len(Memory(path)) == len(again)


def test_a_memory_path_that_is_a_folder_plays_on_without_keeping_anything(cfg, tmp_path, caplog):
    folder = tmp_path / "learning" / "memory.sqlite"
    folder.mkdir(parents=True)
    with caplog.at_level(logging.ERROR, "ttbot.strategy.memory"):
        node = StrategyNode(cfg)
    assert "cannot be replaced" in caplog.records[0].getMessage()
    assert folder.is_dir()  # not moved: not a memory file
    h = Harness(node)
    assert all(play(h, i).ok for i in range(1, 4)) and node.counters()["learned"] == 3


def test_disk_full_keeps_the_memory_readable_and_learning_and_writes_when_it_can(cfg, caplog):
    """SQLite's page limit stands in for a full disk: 'database or disk is full'."""
    node = StrategyNode(cfg)
    h = Harness(node)
    memory = node.learner.memory
    for i in range(1, 4):
        play(h, i)
    pages = memory._db.execute("PRAGMA page_count").fetchone()[0]
    memory._db.execute(f"PRAGMA max_page_count = {pages}")
    with caplog.at_level(logging.ERROR, "ttbot.strategy.memory"):
        for i in range(4, 60):
            assert play(h, i).ok
    assert node.counters()["learned"] == 59 and node.counters()["memory_unsaved"] > 0
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and "database or disk is full" in errors[0]  # logged once
    assert len(Memory(memory_file(cfg))) < 59  # the file stays readable, with what fitted
    memory._db.execute("PRAGMA max_page_count = 1000000")  # space again
    play(h, 60)
    assert node.counters()["memory_unsaved"] == 0
    node.close()
    assert len(Memory(memory_file(cfg))) == 60


def test_a_plan_that_fails_unforeseen_is_a_refusal_not_a_dead_service(cfg, monkeypatch):
    node = StrategyNode(cfg)

    def broken(*_args, **_kwargs):
        raise np.linalg.LinAlgError("SVD did not converge")

    monkeypatch.setattr(node.planner, "plan", broken)
    reply = Harness(node).send(PlanRequest(request_id=5, prediction=PREDICTION, mode="cooperative"), 10.0)[0]
    assert (reply.ok, reply.request_id, reply.reason) == (False, 5, "error: LinAlgError")
    assert node.counters()["plan_errors"] == 1
