"""Benchmark cases of the tracker, and its accuracy on recorded real flights of two set-ups.

tracking.real_data, for each data set (tt3d: rallies of two players; spindoe: a launcher's
heavy spins, with each flight's spin measured): the set split in two halves (recorded.py),
the set-up calibrated on the fitting half only (`ttbot calibrate table`: the surface plane,
its restitution, the net; `ttbot calibrate flight --fit k_d`: the drag; `ttbot calibrate
tracker`: the spin prior, spin_prior.py), then this tracker
and the polynomial baseline (baseline.py) scored on both halves at 100, 200 and 300 ms before
the crossing of y = -1.2 m; for spindoe also the spin estimate against the measured spins.
The flight model's other constants (lift, friction) are the default config's, fitted on the
spindoe fitting half with its measured spins (docs/design/tracking.md).

tracking.long_recording: `ttbot predict` over a recording of 10^6 rows (model flights at 200 Hz
with 3 mm noise, 0.3 s apart), its wall time and rate.

tracking.transfer: the constants fitted on each set's fitting half (lift and friction: on
spindoe with the measured spins, on tt3d with each flight's spin as an unknown) and the other
set scored with them, in both directions.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from ttbot.physics.model import BallState, PhysicsParams
from ttbot.physics.trajectory import Stop, fly
from ttbot.settings import Config
from ttbot.sim.ball_states import shared_data_dir
from ttbot.tools import predict_cmd
from ttbot.tools.args import command_parser, run_command
from ttbot.tools.bench_case import Case
from ttbot.tracking.evaluation import evaluate, spin_summary, summarise
from ttbot.tracking.filter import BallTracker, TrackerConfig
from ttbot.tracking.flight_fit import fit_flights
from ttbot.tracking.hitting import predict_hit
from ttbot.tracking.recorded import Recorded, load_set
from ttbot.tracking.spin_prior import choose_spin_prior
from ttbot.tracking.table_fit import apply, calibrate_table

HORIZONS_S = (0.1, 0.2, 0.3)
PLANE_Y_M = -1.2
SETS = ("tt3d-trajectories", "spindoe-trajectories")
LIFT_AND_FRICTION = ("k_m", "lift_saturation_s", "friction")
LONG_TRACK = 30  # samples (0.17 s at tt3d's 180 Hz, 0.21 s at spindoe's 143 Hz)
START = BallState.of(0.0, [0.2, 1.3, 0.30], [-0.3, -6.0, 1.0], [60.0, -20.0, 30.0])


def _observations(cfg: Config, n: int = 60) -> list[tuple[float, np.ndarray]]:
    rng = np.random.default_rng(0)
    out, state = [], START
    for k in range(n):
        state = fly(state, cfg.physics, Stop(bounces_allowed=1, until_t=(k + 1) / 200.0)).state
        out.append((state.t, state.p + rng.normal(0, 0.003, 3)))
    return out


def _update(cfg: Config) -> Callable[[], object]:
    obs = _observations(cfg)
    tracker = BallTracker(cfg.physics, cfg.tracker)
    for t, z in obs[:10]:
        tracker.update(t, z)
    base = tracker.x.copy(), tracker.P.copy(), tracker.t
    steps = itertools.cycle(obs[10:40])

    def one() -> object:
        t, z = next(steps)
        if t <= tracker.t:  # wrapped around: back to the state after the tenth observation
            tracker.x, tracker.P, tracker.t = base[0].copy(), base[1].copy(), base[2]
        return tracker.update(t, z)

    return one


def _predict(cfg: Config) -> Callable[[], object]:
    tracker = BallTracker(cfg.physics, cfg.tracker)
    for t, z in _observations(cfg, 30):
        tracker.update(t, z)
    return lambda: predict_hit(tracker, cfg.hitting.plane_y_m, cfg.hitting.bounces_allowed)


class _SetUp:
    """A data set's halves and the set-up calibrated on its fitting half."""

    def __init__(self, cfg: Config, name: str) -> None:
        data = load_set(shared_data_dir(cfg.paths) / name)
        self.name, self.unusable = name, data.unusable
        self.fitting, self.held_out = data.halves()
        self.surface = calibrate_table(self.fitting, cfg.physics.table, cfg.physics.ball.radius_m)
        table = cfg.physics.table if self.surface is None else apply(self.surface, cfg.physics.table)
        physics = replace(cfg.physics, table=table)
        self.drag = fit_flights(self.fitting, physics, ("k_d",), use_measured_spins=False)
        self.physics = physics if self.drag is None else self.drag.physics(physics)
        bounces = cfg.hitting.bounces_allowed
        self.spin_prior = choose_spin_prior(self.fitting, self.physics, cfg.tracker, PLANE_Y_M, bounces)
        self.tracker = cfg.tracker if self.spin_prior is None else self.spin_prior.tracker(cfg.tracker)

    def calibration(self) -> dict:
        s, d = self.surface, self.drag
        return {
            "fitted_on": f"fitting half ({len(self.fitting)} flights)",
            "surface_z_m": s and round(s.z0_m, 4),
            "surface_slope": s and [round(v, 5) for v in s.slope],
            "contacts": s and s.contacts,
            "restitution": s and s.restitution and round(s.restitution, 3),
            "has_net": self.physics.table.has_net,
            "k_d": d and round(d.constants["k_d"], 4),
            "k_d_flights": d and d.flights,
            "sigma_spin0_radps": self.tracker.sigma_spin0_radps,
            "spin_prior_medians_m": self.spin_prior
            and {f"{k:g}": v and round(v, 4) for k, v in self.spin_prior.medians_m.items()},
            "spin_prior_beats_config": self.spin_prior
            and {f"{k:g}": round(v, 2) for k, v in self.spin_prior.beats_config.items()},
        }


_SETUPS: dict[tuple[int, str], _SetUp] = {}


def _setup(cfg: Config, name: str) -> _SetUp | None:
    if not (shared_data_dir(cfg.paths) / name).is_dir():
        return None
    key = (id(cfg), name)
    if key not in _SETUPS:
        _SETUPS[key] = _SetUp(cfg, name)
    return _SETUPS[key]


def _scores(flights: list[Recorded], physics: PhysicsParams, cfg: Config, tracker: TrackerConfig, spin: bool) -> dict:
    errors, skipped = evaluate(flights, physics, tracker, PLANE_Y_M, HORIZONS_S, cfg.hitting.bounces_allowed)
    out: dict = {"not_scored": skipped}
    for predictor in ("tracker", "baseline"):
        out[predictor] = {f"{int(h * 1000)}ms": summarise(errors, h, predictor) for h in HORIZONS_S}
        # the flights seen long enough by then: how much of a half's figure is its short tracks
        out[predictor][f"200ms_from_{LONG_TRACK}_samples"] = summarise(errors, 0.2, predictor, LONG_TRACK)
    if spin:
        out["spin"] = {f"{int(h * 1000)}ms": spin_summary(errors, h) for h in HORIZONS_S}
    return out


def _real_data(cfg: Config) -> Callable[[], object]:
    setup = _setup(cfg, SETS[0])
    if setup is None:
        return lambda: None
    return lambda: evaluate(setup.held_out, setup.physics, setup.tracker, PLANE_Y_M, HORIZONS_S)


def _real_figures(cfg: Config) -> dict:
    out: dict = {}
    for name in SETS:
        setup = _setup(cfg, name)
        if setup is None:
            out[name] = {"skipped": f"{name} not found"}
            continue
        spin = name.startswith("spindoe")
        out[name] = {
            "calibration": setup.calibration(),
            "fitting": _scores(setup.fitting, setup.physics, cfg, setup.tracker, spin),
            "held_out": _scores(setup.held_out, setup.physics, cfg, setup.tracker, spin),
        }
    return out


def _transfer_figures(cfg: Config) -> dict:
    """Lift and friction fitted on one set's fitting half, the other set scored with them."""
    setups = {name: _setup(cfg, name) for name in SETS}
    if any(s is None for s in setups.values()):
        return {"skipped": "a data set is missing"}
    out: dict = {}
    for source, target in (SETS, SETS[::-1]):
        s, t = setups[source], setups[target]
        fit = fit_flights(s.fitting, s.physics, LIFT_AND_FRICTION, use_measured_spins=True)
        if fit is None:
            out[f"{source} -> {target}"] = {"skipped": "too few flights to fit"}
            continue
        physics = replace(
            t.physics, ball=replace(t.physics.ball, **{k: fit.constants[k] for k in LIFT_AND_FRICTION[:2]})
        )
        physics = replace(physics, table=replace(physics.table, friction=fit.constants["friction"]))
        out[f"{source} -> {target}"] = {
            "fitted": {k: round(v, 5) for k, v in fit.constants.items()},
            "errors": {k: round(v, 5) for k, v in fit.errors.items()},
            "lift_coefficient_max": round(fit.lift_coefficient_max(s.physics), 3),
            "measured_spins": fit.measured_spins,
            "flights": fit.flights,
            "rejected": len(fit.rejected),
            "rms_median_m": round(fit.rms_median_m, 4),
            "scored_held_out": _scores(t.held_out, physics, cfg, t.tracker, spin=False)["tracker"],
        }
    return out


PREDICT_FILE_ROWS = 1_000_000


def _predict_file_figures(cfg: Config) -> dict:
    rng = np.random.default_rng(1)
    flights = []
    for _ in range(50):
        start = BallState.of(
            0.0, [rng.uniform(-0.4, 0.4), 1.3, 0.3], [0.0, rng.uniform(-8, -4), rng.uniform(0, 1)], rng.normal(0, 80, 3)
        )
        flights.append(np.array([s for _, s in _samples(cfg, start, 0.6)]))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "session.csv"
        with open(path, "w") as fh:
            fh.write("t,x,y,z\n")
            rows, t0 = 0, 0.0
            while rows < PREDICT_FILE_ROWS:
                p = flights[rows % len(flights)][: PREDICT_FILE_ROWS - rows]
                times = t0 + np.arange(len(p)) / 200.0
                fh.writelines(f"{t:.5f},{x:.5f},{y:.5f},{z:.5f}\n" for t, (x, y, z) in zip(times, p, strict=True))
                rows, t0 = rows + len(p), times[-1] + 0.3
        start = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()) as out, contextlib.redirect_stderr(io.StringIO()) as err:
            code = run_command(*command_parser([predict_cmd]), ["predict", "--input", str(path)])
        seconds = time.perf_counter() - start
    lines = out.getvalue().count("\n")
    return {
        "rows": rows,
        "exit": code,
        "lines": lines,
        "seconds": round(seconds, 1),
        "rows_per_s": round(rows / seconds),
        "progress_lines": err.getvalue().count("rows/s"),
        "target_s": 60,
    }


def _samples(cfg: Config, start: BallState, duration_s: float):
    """(t, noisy position) of a model flight at 200 Hz until it ends."""
    rng = np.random.default_rng(int(abs(start.v[1]) * 1000))
    for k in range(int(duration_s * 200)):
        flight = fly(start, cfg.physics, Stop(bounces_allowed=2, until_t=k / 200.0))
        if flight.end != "time" and k:
            return
        yield k / 200.0, flight.state.p + rng.normal(0.0, 0.003, 3)


CASES = [
    Case("tracking.update", _update, target_s=100e-6),
    Case("tracking.predict", _predict, target_s=0.5e-3),
    Case("tracking.real_data", _real_data, figures=_real_figures),
    Case("tracking.long_recording", None, figures=_predict_file_figures),
    Case("tracking.transfer", None, figures=_transfer_figures),
]
