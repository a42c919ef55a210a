"""`ttbot predict` and `ttbot calibrate table|flight|tracker` on recorded flights, and on bad input.

Every bad input ends in one clear line and exit status 2, or a counted skip; never a
traceback or a hang. Model-made flights stand in for recordings (their truth is known).
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from ttbot.physics.model import BallState
from ttbot.physics.trajectory import Stop, fly
from ttbot.tools import predict_cmd
from ttbot.tools.cli import main

RATE_HZ = 200.0


def flight_rows(physics, start: BallState, duration_s: float, t0: float = 0.0, sigma_m: float = 0.0, seed: int = 0):
    """Samples of a model flight until duration_s or until it ends (the net, off the table)."""
    rng = np.random.default_rng(seed)
    times, p = [0.0], [start.p]
    for t in np.arange(1.0, duration_s * RATE_HZ) / RATE_HZ:
        flight = fly(start, physics, Stop(bounces_allowed=2, until_t=t))
        if flight.end != "time":
            break
        times.append(t)
        p.append(flight.state.p)
    return np.column_stack([np.array(times) + t0, np.array(p) + rng.normal(0.0, sigma_m, (len(times), 3))])


def write(path, rows, header="t,x,y,z"):
    path.write_text(header + "\n" + "".join(",".join(f"{v:.6f}" for v in r) + "\n" for r in rows))
    return path


INCOMING = BallState.of(0.0, [0.1, 1.2, 0.30], [0.0, -7.0, 0.8], [40.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def one_flight(cfg, tmp_path_factory):
    return write(tmp_path_factory.mktemp("rec") / "flight.csv", flight_rows(cfg.physics, INCOMING, 0.45, sigma_m=0.001))


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_predict_gives_one_line_per_row_and_the_crossing_once_tracking(cfg, one_flight, capsys):
    code, out, err = run(capsys, "predict", "--json", "--input", str(one_flight))
    assert code == 0 and err == ""
    rows = [json.loads(line) for line in out.splitlines()]
    assert len(rows) == 90
    truth = fly(INCOMING, cfg.physics, Stop(plane_y=-1.2, bounces_allowed=1)).state
    last = next(r for r in reversed(rows) if r["t_hit"] is not None and r["t"] < truth.t - 0.05)
    assert abs(last["t_hit"] - truth.t) < 0.003 and np.hypot(*(np.array(last["hit"]) - truth.p)[[0, 2]]) < 0.01


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("", "found 'an empty file'"),
        ("t,x,y,z\n", "rows: expected at least one row t,x,y,z, found 'none'"),
        ("a,b,c\n1,2,3\n", "header: expected columns t (or Timestamp), x, y, z, found 'a,b,c'"),
        ("t,x,y,z\nnan,1,2,3\n0.1,nan,0,0\n", "found 'none usable'"),
        ("t,x,y,z\n0.1,1e300,0,0\n", "found 'none usable'"),
    ],
)
def test_predict_on_a_file_without_usable_rows_is_one_error_line(tmp_path, capsys, content, message):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    code, _, err = run(capsys, "predict", "--input", str(path))
    assert code == 2 and message in err and "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("ttbot: error:")


def test_predict_on_a_folder_a_missing_or_a_binary_file_is_one_error_line(tmp_path, capsys):
    binary = tmp_path / "b.csv"
    binary.write_bytes(b"\xff\xfe\x00\x81\x00garbage\n")
    for path, message in ((tmp_path, "found 'a folder'"), (tmp_path / "none.csv", "no such file"), (binary, "binary")):
        code, _, err = run(capsys, "predict", "--input", str(path))
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1


def test_bad_rows_are_skipped_counted_and_the_rest_predicted(cfg, tmp_path, capsys):
    rows = flight_rows(cfg.physics, INCOMING, 0.3)
    text = "t,x,y,z\n" + "".join(",".join(f"{v:.6f}" for v in r) + "\n" for r in rows[:20])
    text += "0.5,1\n"  # a short row
    text += "0.6,nan,0,0\n0.7,1e300,0,0\n"  # NaN, absurd
    text += "0.01,0,0,0\n"  # time going backwards
    text += "".join(",".join(f"{v:.6f}" for v in r) + "\n" for r in rows[20:])
    path = tmp_path / "mixed.csv"
    path.write_text(text)
    code, out, err = run(capsys, "predict", "--input", str(path))
    assert code == 0 and len(out.splitlines()) == len(rows)
    assert "1 malformed, 1 not finite, 1 out of range, 1 time backwards" in err
    assert "crossing y=-1.20" in out


def test_predict_on_a_single_point_and_on_a_flight_without_a_bounce(cfg, tmp_path, capsys):
    single = write(tmp_path / "one.csv", [[0.0, 0.1, 1.2, 0.3]])
    code, out, _ = run(capsys, "predict", "--input", str(single))
    assert code == 0 and out.strip() == "one.csv t=0.0000s: no prediction yet"
    lob = BallState.of(0.0, [0.0, 1.0, 0.5], [0.0, -9.0, 1.5])  # over the whole table without touching it
    no_bounce = write(tmp_path / "lob.csv", flight_rows(cfg.physics, lob, 0.25))
    code, out, _ = run(capsys, "predict", "--json", "--input", str(no_bounce))
    assert code == 0 and any(json.loads(line)["t_hit"] is not None for line in out.splitlines())


@pytest.mark.parametrize("plane", ["nan", "inf", "5", "-1e300"])
def test_a_plane_that_is_no_hitting_plane_is_one_error_line(one_flight, capsys, plane):
    code, out, err = run(capsys, "predict", f"--plane-y={plane}", "--input", str(one_flight))
    assert code == 2 and out == "" and "--plane-y" in err and "expected a number from -3.0 to 0.0 m" in err


def test_a_long_recording_is_tracked_in_blocks_with_the_output_of_one_tracker(cfg, tmp_path, monkeypatch, capsys):
    """Blocks cut at gaps go to worker processes; the lines are those of a single tracker."""
    rows = [flight_rows(cfg.physics, INCOMING, 0.45, t0=k * 1.0, sigma_m=0.002, seed=k) for k in range(40)]
    path = write(tmp_path / "long.csv", np.concatenate(rows))
    monkeypatch.setattr("ttbot.tracking.recorded.CHUNK_ROWS", 500)
    monkeypatch.setattr(predict_cmd, "PROGRESS_S", 0.0)
    code, parallel, err = run(capsys, "predict", "--json", "--input", str(path))
    assert code == 0 and "rows/s" in err  # progress on stderr
    monkeypatch.setattr(predict_cmd, "MAX_WORKERS", 1)
    code, single, _ = run(capsys, "predict", "--json", "--input", str(path))
    assert parallel == single and len(single.splitlines()) == sum(len(r) for r in rows)


def test_a_recording_without_gaps_is_followed_by_one_tracker_in_bounded_blocks(cfg, tmp_path, monkeypatch, capsys):
    rows = flight_rows(cfg.physics, INCOMING, 0.45)
    path = write(tmp_path / "steady.csv", rows)
    monkeypatch.setattr("ttbot.tracking.recorded.CHUNK_ROWS", 16)
    monkeypatch.setattr(predict_cmd, "MAX_BLOCK_ROWS", 20)
    code, blocks, _ = run(capsys, "predict", "--json", "--input", str(path))
    monkeypatch.setattr(predict_cmd, "MAX_BLOCK_ROWS", 10_000)
    monkeypatch.setattr(predict_cmd, "MAX_WORKERS", 1)
    _, whole, _ = run(capsys, "predict", "--json", "--input", str(path))
    assert code == 0 and blocks == whole


def set_up_flights(cfg, tmp_path, surface_z: float, slope_y: float, n: int = 12):
    """Model flights on a table whose surface is at z = surface_z + slope_y y, bouncing all over it."""
    table = replace(
        cfg.physics.table, surface_z_m=surface_z, surface_slope=(0.0, slope_y), restitution=0.93, has_net=False
    )
    physics = replace(cfg.physics, table=table)
    rng = np.random.default_rng(5)
    paths = []
    for k in range(n):
        start = BallState.of(0.0, [rng.uniform(-0.4, 0.4), 1.3, 0.2], [0.0, rng.uniform(-7, -3), 0.5], [0, 0, 0])
        paths.append(write(tmp_path / f"{k:03d}.csv", flight_rows(physics, start, 0.5, sigma_m=0.001, seed=k)))
    return paths


def test_calibrate_table_finds_a_tilted_surface_and_prints_the_overlay(cfg, tmp_path, capsys):
    paths = set_up_flights(cfg, tmp_path, -0.024, 0.008)
    code, out, _ = run(capsys, "calibrate", "table", *map(str, paths))
    assert code == 0
    overlay = tmp_path / "table.toml"
    overlay.write_text("\n".join(line for line in out.splitlines() if not line.startswith("#")))
    from ttbot.settings import load_config

    table = load_config([str(overlay)]).physics.table
    assert table.surface_z_m == pytest.approx(-0.024, abs=0.002)
    assert table.surface_slope[1] == pytest.approx(0.008, abs=0.002)
    assert table.restitution == pytest.approx(0.93, abs=0.03)
    code, _, err = run(capsys, "predict", "--config", str(overlay), "--input", str(paths[0]))
    assert code == 0 and err == ""


@pytest.mark.parametrize(
    ("content", "rows"),
    [("", None), ("t,x,y,z\n", None), ("t,x,y,z\nnan,nan,nan,nan\n", None), (None, [[0.0, 0.1, 1.2, 0.3]])],
)
def test_calibrate_table_without_any_usable_flight_is_one_error_line(tmp_path, capsys, content, rows):
    path = tmp_path / "bad.csv"
    if rows is None:
        path.write_text(content)
    else:
        write(path, rows)
    code, out, err = run(capsys, "calibrate", "table", str(path))
    assert code == 2 and out == "" and "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("ttbot: error:")


def test_calibrate_table_on_flights_without_a_bounce_says_it_found_none(cfg, tmp_path, capsys):
    lob = BallState.of(0.0, [0.0, 1.0, 0.5], [0.0, -9.0, 1.5])
    paths = [write(tmp_path / f"{k}.csv", flight_rows(cfg.physics, lob, 0.25, seed=k)) for k in range(3)]
    code, _, err = run(capsys, "calibrate", "table", *map(str, paths), str(tmp_path))  # and a folder
    assert code == 2 and "bounces: expected three table contacts or more" in err
    assert "skipped" in err and "a folder" in err


def test_calibrate_table_on_a_long_recording_goes_through_it_flight_by_flight(cfg, tmp_path, capsys):
    rows = [flight_rows(cfg.physics, INCOMING, 0.45, t0=k * 1.0, seed=k) for k in range(30)]
    path = write(tmp_path / "session.csv", np.concatenate(rows))
    code, out, _ = run(capsys, "calibrate", "table", str(path))
    assert code == 0 and out.startswith("# 30 flights, 30 contacts")


def test_calibrate_flight_recovers_the_drag_of_model_flights(cfg, tmp_path, capsys):
    truth = replace(cfg.physics, ball=replace(cfg.physics.ball, k_d=0.14))
    rng = np.random.default_rng(2)
    paths = []
    for k in range(6):
        start = BallState.of(0.0, [0.0, 1.3, 0.3], [0.0, rng.uniform(-8, -5), 0.6], rng.normal(0, 60, 3))
        paths.append(write(tmp_path / f"{k}.csv", flight_rows(truth, start, 0.45, sigma_m=0.001, seed=k)))
    code, out, err = run(capsys, "calibrate", "flight", "--fit", "k_d", *map(str, paths))
    assert code == 0, err
    assert float(out.split("k_d = ")[1].split()[0]) == pytest.approx(0.14, abs=0.005)


def test_calibrate_flight_with_bad_arguments_is_one_error_line(one_flight, tmp_path, capsys):
    code, _, err = run(capsys, "calibrate", "flight", "--fit", "k_d,gravity", str(one_flight))
    assert code == 2 and "--fit" in err
    code, _, err = run(capsys, "calibrate", "flight", "--spins", str(tmp_path / "none.csv"), str(one_flight))
    assert code == 2 and "spins" in err
    spins = tmp_path / "spins.csv"
    spins.write_text("file,wx,wy,wz\nother.csv,1,2,3\n")
    code, _, err = run(capsys, "calibrate", "flight", "--spins", str(spins), str(one_flight))
    assert code == 2 and "a spin for every flight" in err
    code, _, err = run(capsys, "calibrate", "flight", str(one_flight))
    assert code == 2 and "three flights" in err


def test_calibrate_tracker_prints_the_spin_prior_overlay_the_config_takes(cfg, tmp_path, capsys):
    rng = np.random.default_rng(4)
    paths = []
    for k in range(4):
        start = BallState.of(0.0, [0.1, 1.2, 0.3], [0.0, rng.uniform(-7.5, -6.5), 0.8], [rng.normal(0, 60), 0, 0])
        paths.append(write(tmp_path / f"{k}.csv", flight_rows(cfg.physics, start, 0.5, sigma_m=0.002, seed=k)))
    code, out, err = run(capsys, "calibrate", "tracker", *map(str, paths))
    assert code == 0, err
    assert out.startswith("# 4 flights scored 200 ms before y = -1.2 m")
    overlay = tmp_path / "tracker.toml"
    overlay.write_text(out)
    from ttbot.settings import load_config

    chosen = float(out.split("sigma_spin0_radps = ")[1])
    assert load_config([str(overlay)]).tracker.sigma_spin0_radps == chosen


def test_calibrate_tracker_on_too_few_flights_or_a_bad_plane_is_one_error_line(one_flight, tmp_path, capsys):
    code, out, err = run(capsys, "calibrate", "tracker", str(one_flight))
    assert code == 2 and out == "" and "3 flights or more crossing y = -1.2 m" in err
    code, _, err = run(capsys, "calibrate", "tracker", "--plane-y", "nan", str(one_flight))
    assert code == 2 and "--plane-y" in err and "Traceback" not in err
    empty = write(tmp_path / "empty.csv", [], header="t,x,y,z")
    code, _, err = run(capsys, "calibrate", "tracker", str(empty))
    assert code == 2 and err.strip().splitlines()[-1].startswith("ttbot: error:")
