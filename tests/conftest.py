"""Shared fixtures: the default config and the data from elsewhere (skipped when absent); no test
leaves a thread that would keep the interpreter from exiting.

Two markers sort the suite (applied here, from one table, so a test module stays about behaviour):
- `slow`: a test that starts real processes, plays rallies or runs long searches (a second or
  more each); `make check` leaves them out, `make test` runs them.
- `alone`: a test that measures time against the wall clock (real-time rallies, timer wake-ups);
  `make test` runs these after the parallel part, with nothing else on the cores.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from ttbot.settings import Config, load_config
from ttbot.sim.ball_states import shared_data_dir

# pylon reads this when its transport layers load (the first import of pypylon in a process):
# every test process and its children see Basler's four emulated cameras, 0815-0000..0003
os.environ.setdefault("PYLON_CAMEMU", "4")

SLOW_MODULES = {
    "arm/test_canopen.py",
    "arm/test_eds_variants.py",
    "arm/test_units.py",
    "fuzz/test_fuzz_services.py",
    "perception/test_calibration.py",
    "record/test_recorder.py",
    "services/test_arm_faults.py",
    "services/test_arm_fuzz.py",
    "services/test_arm_reset.py",
    "services/test_auth.py",
    "services/test_control.py",
    "services/test_drives_process.py",
    "services/test_tcp_squat.py",
    "tools/test_arm_probe.py",
    "tools/test_keys_cmd.py",
    "tools/test_record_commands.py",
    "tools/test_sim_recording.py",
    "tools/test_sim_system.py",
    "tools/test_soak_cmd.py",
    "tools/test_supervisor.py",
    "tools/test_view.py",
    "tools/test_view_auth.py",
    "tracking/test_real_data.py",
}
SLOW_TESTS = {
    "sim/test_predictability.py::test_the_learnable_floors_returns_are_compensated_ones",
    "sim/test_predictability.py::test_the_learnable_floor_is_what_the_best_predictor_leaves_of_the_spread",
    "sim/test_predictability.py::test_the_same_seed_gives_the_same_learnable_floor",
    "sim/test_player.py::test_experiment_competitive_prints_the_table_for_each_level_and_writes_the_figure",
    "sim/test_player.py::test_the_players_returns_land_on_the_robots_half_most_of_the_time_at_club_level",
    "sim/test_player.py::test_the_same_seed_gives_the_same_table",
    "perception/test_perception.py::test_a_whole_flight_is_triangulated_within_3_mm_rms",
    "sim/test_experiment.py::test_without_compensation_the_returns_land_long_like_the_papers",
    "sim/test_changes.py::test_after_a_racket_swap_the_level_brings_the_landing_back_and_a_memory_that_never_forgets_does_not",
    "services/test_runtime.py::test_ttbot_status_exits_1_and_shows_the_reason_when_a_service_is_not_running",
    "services/test_runtime.py::test_100k_malformed_messages_do_not_stop_the_other_inputs_nor_the_heartbeat",
    "services/test_runtime.py::test_3000_plan_requests_do_not_silence_the_strategy_engine",
    "services/test_runtime.py::test_a_service_drops_and_counts_malformed_messages_and_stops_on_sigterm",
    "services/test_transport.py::test_a_service_process_beats_reloads_on_sighup_and_stops_cleanly_on_sigterm",
    "tools/test_cli.py::test_config_check_accepts_the_default_and_reports_bad_config_in_one_line",
    "tools/test_cli.py::test_the_operator_commands_load_neither_the_arm_model_nor_the_viewer",
    "bus/test_wire_equivalence.py::test_mutated_bodies_get_the_checked_decoders_decisions",
}
ALONE = {
    "tools/test_sim_system.py",  # rallies at time scale 1: the robot's real-time figures
    "perception/test_pylon_rig.py",  # emulated cameras at their rate: a busy host misses triggers
    # counts the test loop's cycles against the drives' wall-clock heartbeat timeout
    "services/test_arm_faults.py::test_a_lost_heartbeat_quick_stops_every_drive_within_three_syncs",
    "services/test_transport.py::test_a_timer_tick_is_one_wake_up_of_the_loop_and_never_early",
    # the automatic reset's wait, in the test loop's real-time cycles
    "services/test_arm_faults.py::test_a_lapsed_lease_clears_soon_after_the_fsm_is_back_and_the_arm_stands",
    "services/test_arm_faults.py::test_a_lost_heartbeat_that_comes_back_clears_by_the_automatic_rule",
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    root = Path(__file__).parent
    for item in items:
        module = item.path.relative_to(root).as_posix()
        test = f"{module}::{item.originalname}"
        if module in SLOW_MODULES or test in SLOW_TESTS or module in ALONE or test in ALONE:
            item.add_marker(pytest.mark.slow)
        if module in ALONE or test in ALONE:
            item.add_marker(pytest.mark.alone)


@pytest.fixture(scope="session")
def cfg() -> Config:
    return load_config()


@pytest.fixture(scope="session")
def shared_data(cfg: Config) -> Path:
    path = shared_data_dir(cfg.paths)
    if not path.is_dir():
        pytest.skip(f"shared data not found at {path} (set TTBOT_SHARED_DATA)")
    return path


@pytest.fixture(autouse=True)
def no_thread_left_behind() -> Iterator[None]:
    """A non-daemon thread a test leaves running is joined at interpreter exit: pytest would never
    end after its summary (a thread blocked in zmq's Context.term waits for ever)."""
    before = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 5.0
    while (left := [t for t in threading.enumerate() if t not in before and t.is_alive() and not t.daemon]) and (
        time.monotonic() < deadline
    ):
        time.sleep(0.05)
    assert not left, f"threads still running after the test: {[t.name for t in left]}"
