"""The chaos soak's arithmetic: a fault's cost is measured from its cause's end to the next hit,
its misses from the injection; play between faults counts apart; memory growth by process."""

from __future__ import annotations

from ttbot.sim.soak import Event, Fault, between_faults, fault_rows, rss_growth


def timeline() -> list[Event]:
    return [
        Event(1.0, "hit"),
        Event(2.0, "hit"),
        Event(10.2, "fsm", "fault"),
        Event(10.4, "miss", "no contact"),
        Event(11.5, "fsm", "recovery"),
        Event(11.9, "fsm", "waiting"),
        Event(12.0, "fsm", "tracking"),
        Event(12.1, "fsm", "striking"),
        Event(12.3, "hit"),
        Event(15.0, "hit"),
        Event(16.0, "miss", "no contact"),
        Event(17.0, "hit"),
    ]


def test_a_faults_cost_runs_from_its_causes_end_to_the_next_hit_and_counts_the_misses_since_injection():
    (row,) = fault_rows([Fault("kill:fsm", 10.0, 11.0)], timeline())
    assert row.cause_s == 1.0 and abs(row.to_next_hit_s - 1.3) < 1e-9
    assert abs(row.to_ready_s - 0.9) < 1e-9  # out of fault into waiting at 11.9 s
    assert row.missed == 1 and row.back_in_play  # the ball in flight is allowed
    assert row.fsm_path == ["fault", "recovery", "waiting", "tracking", "striking"]
    (calm,) = fault_rows([Fault("kill:recorder", 13.0, 13.2)], timeline())
    assert calm.to_ready_s == 0.0 and calm.missed == 0 and calm.fsm_path == []  # play never stopped


def test_a_fault_whose_cause_never_ended_or_after_which_no_hit_came_is_not_back_in_play():
    never, late = fault_rows([Fault("disk", 10.0), Fault("kill:sim", 13.0, 14.0)], timeline()[:8])
    assert never.to_next_hit_s is None and not never.back_in_play
    assert late.to_next_hit_s is None and not late.back_in_play
    (slow,) = fault_rows([Fault("kill:arm", 9.0, 9.1)], [*timeline()[:5], Event(12.0, "fsm", "waiting")])
    assert slow.to_ready_s > 2.0 and not slow.back_in_play


def test_a_contact_while_the_fsm_recovers_is_not_the_return_that_ends_a_faults_window():
    """The arm stopped 1 s, the fsm in fault, then recovering; the racket
    touched the ball on its way (a weak hit, then the ball bounced on the robot's half): that
    ball is the fault's, and the fault's cost runs to the next return the fsm struck."""
    events = [
        Event(10.0, "hit"),
        Event(10.1, "fsm", "fault"),
        Event(11.4, "fsm", "recovery"),
        Event(11.45, "hit"),
        Event(11.7, "fsm", "waiting"),
        Event(12.0, "miss", "the return bounced on the robot's half"),
        Event(13.3, "fsm", "tracking"),
        Event(13.5, "fsm", "striking"),
        Event(13.9, "hit"),
    ]
    (row,) = fault_rows([Fault("stop:arm", 10.0, 11.05)], events)
    assert abs(row.to_next_hit_s - 2.85) < 1e-9 and abs(row.to_ready_s - 0.65) < 1e-9
    assert row.missed == 1 and row.back_in_play
    assert between_faults([Fault("stop:arm", 10.0, 11.05)], events) == {"hits": 0, "misses": 0}


def test_misses_outside_every_faults_window_are_counted_between_faults():
    counts = between_faults([Fault("kill:fsm", 10.0, 11.0)], timeline())
    assert counts == {"hits": 4, "misses": 1}  # the miss at 16 s is play's own


def test_resident_sets_may_grow_ten_percent_or_ten_megabytes():
    mb = 2**20
    grown = rss_growth(
        {"arm": 100 * mb, "sim": 300 * mb, "fsm": 50 * mb}, {"arm": 109 * mb, "sim": 340 * mb, "fsm": 61 * mb}
    )
    assert grown["arm"]["ok"] and not grown["sim"]["ok"] and not grown["fsm"]["ok"]
