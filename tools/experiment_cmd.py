"""`ttbot experiment`: the paper's experiment in simulation, its table and its figures; with
--competitive, the landing-point policies against the simulated player."""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from ttbot.config import config_dir
from ttbot.errors import ConfigError
from ttbot.record import figures
from ttbot.settings import Config, load_config
from ttbot.sim.ball_states import load_ball_states, shared_data_dir
from ttbot.sim.changes import run_changes
from ttbot.sim.experiment import ExperimentResult, play_match, policies, run_experiment
from ttbot.sim.predictability import LearnableFloor, held_out_errors, learnable_floors
from ttbot.sim.robustness import check_targets, draw_world
from ttbot.strategy.learning import query


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("experiment", parents=[common], help="the paper's landing-control experiment in simulation")
    p.add_argument("--json", action="store_true", help="one JSON object on the last line")
    p.add_argument("--plot", type=Path, metavar="DIR", help="write the landing scatters and the error surface")
    p.add_argument(
        "--worlds", type=int, default=0, metavar="N",
        help="instead: N worlds drawn around the configured one (app/sim/robustness.py), the targets on each",
    )  # fmt: skip
    p.add_argument(
        "--predictability", action="store_true",
        help="also: how well the query predicts the held-out residuals of the final memory (app/sim/predictability.py)",
    )  # fmt: skip
    p.add_argument(
        "--learnable", action="store_true",
        help="also: the learnable floor of each regime, the spread that the best predictor of the query leaves "
        "(sim.experiment.learnable, app/sim/predictability.py; about two minutes more)",
    )  # fmt: skip
    p.add_argument(
        "--changes", action="store_true",
        help="instead: the world changes during the session (new balls, racket swap, rubber wear: "
        f"app/sim/changes.py), how soon the landing error is back; the figure {CHANGES_FIGURE} in --plot DIR, "
        f"else in {COMPETITIVE_DIR}",
    )  # fmt: skip
    p.add_argument(
        "--competitive", action="store_true",
        help="instead: the landing-point policies against the simulated player at each level of sim.match "
        f"(app/sim/player.py), its table and figure ({COMPETITIVE_FIGURE} in --plot DIR, else in {COMPETITIVE_DIR})",
    )  # fmt: skip
    return {"experiment": run}


COMPETITIVE_DIR = Path("var/experiment")
MODES = ("cooperative", "competitive")  # cooperative play and the policies of competitive play, as --mode sets them
COMPETITIVE_FIGURE = "competitive.png"
CHANGES_FIGURE = "changes.png"


def run(args: argparse.Namespace, cfg: Config) -> int:
    balls = load_ball_states(shared_data_dir(cfg.paths) / cfg.sim.ball_states).towards_robot()
    if args.competitive:
        return _competitive(args, cfg, balls)
    if args.worlds:
        return _worlds(args, cfg, balls)
    if args.changes:
        return _changes(args, cfg, balls)
    start = time.perf_counter()
    result = run_experiment(cfg, balls)
    seconds = time.perf_counter() - start
    summary = result.summary()
    target_y = result.noise_floor.target_yz[0]
    print(
        f"target Y = {target_y:.3f} m (Cid {cfg.sim.experiment.cid}), "
        f"{cfg.sim.experiment.offline_returns} offline returns, "
        f"memory {len(result.learner.memory)} records, {seconds:.1f} s"
    )
    spin = "spin seen" if cfg.strategy.use_spin_estimate else "spin unseen"
    print(
        f"{'condition':<20} {'n':>5} {'mean Y (m)':>11} {'std Y (m)':>10} {'mean error (m)':>15} {'hit rate':>9}"
        f" {'std / none':>10}"
    )
    for regime, rows in ((spin, summary["conditions"]), ("spin seen", summary.get("spin_seen", {}))):
        none_std = rows.get("none", {}).get("std_y", math.nan)
        for name, row in rows.items():
            print(
                f"{name + ' (' + regime + ')':<20} {row['n']:>5} {row['mean_y']:>11.4f} {row['std_y']:>10.4f}"
                f" {row['mean_error']:>15.4f} {row['hit_rate']:>9.1%} {row['std_y'] / none_std:>10.2f}"
            )
    print(
        f"noise floor (world physics, true ball: execution and landing noise only): "
        f"std Y {summary['noise_floor_std_y']:.4f} m"
    )
    print(f"model floor (world physics, ball as perceived, {spin}): std Y {summary['model_floor_std_y']:.4f} m")
    if args.learnable:
        floors = learnable_floors(cfg, balls)
        summary["learnable_floor"] = {name: floor.summary() for name, floor in floors.items()}
        for name, floor in floors.items():
            regime = spin if name == "conditions" else "spin seen"
            print(_learnable_line(regime, floor, summary[name].get("none", {}).get("std_y", math.nan), cfg))
    if args.predictability:
        held = held_out_errors(result.learner.memory, cfg.strategy.learning)
        summary["predictability"] = held
        print(
            f"held-out residual y, RMS over the last {held['held_out']} records (fitted on the first "
            f"{held['fitted']}): mean {held['mean']:.4f} m, global linear {held['global_linear']:.4f} m, "
            f"estimator {held['estimator']:.4f} m"
        )
    if args.plot:
        plot(result, summary, cfg, args.plot)
        print(f"plots in {args.plot}")
    if args.json:
        print(json.dumps(summary))
    return 0


def _learnable_line(regime: str, floor: LearnableFloor, none_std_y: float, cfg: Config) -> str:
    spec = cfg.sim.experiment.learnable
    fitted = int(spec.fit_share * floor.returns)
    by_degree = " / ".join(f"{v:.4f}" for v in floor.held_out_std_y.values())
    return (
        f"learnable floor ({regime}: the best polynomial of the query, degree 1 to {spec.degree}, fitted on "
        f"{fitted} returns under full compensation, held out on {floor.returns - fitted}): std Y "
        f"{floor.floor_std_y:.4f} m = {floor.floor_std_y / none_std_y:.2f} x none's (by degree {by_degree}; "
        f"full itself over them {floor.std_y:.4f} m = {floor.std_y / none_std_y:.2f} x)"
    )


def _worlds(args: argparse.Namespace, cfg: Config, balls) -> int:
    """The experiment on each of N drawn worlds: its figures and which of the targets hold."""
    missing = {"none", "xy", "full"} - set(cfg.sim.experiment.conditions)
    if missing:
        raise ConfigError("sim.experiment.conditions", "none, xy and full for the targets", sorted(missing))
    rng = np.random.default_rng(cfg.sim.experiment.seed)
    rows = []
    head = f"{'world':<6} {'drag':>5} {'table e':>7} {'rubber':>6} {'bias deg':>12} {'noise':>5} | "
    print(
        head
        + f"{'none std':>8} {'xy err':>7} {'full err':>8} {'full std':>8} {'noise':>6} {'model':>6} {'hits':>6}"
        + (f" {'learnable (x none)':>18}" if args.learnable else "")
        + " | targets"
    )
    for k in range(args.worlds):
        world = draw_world(cfg.sim.world, cfg.physics.table.restitution, rng)
        world_cfg = replace(cfg, sim=replace(cfg.sim, world=world))
        summary = run_experiment(world_cfg, balls).summary()
        learnable = ""
        if args.learnable:
            floor = learnable_floors(world_cfg, balls)
            summary["learnable_floor"] = {name: f.summary() for name, f in floor.items()}
            lf = floor["conditions"].floor_std_y
            learnable = f" {lf:>10.4f} ({lf / summary['conditions']['none']['std_y']:.2f})"
        targets = check_targets(summary)
        rows.append({"world": asdict(world), "summary": summary, "targets": targets})
        c = summary["conditions"]
        rubber = world.racket_restitution_table[0][1] / cfg.sim.world.racket_restitution_table[0][1]
        noise = world.motion_sigma_speed / cfg.sim.world.motion_sigma_speed
        failed = [name for name, ok in targets.items() if not ok]
        print(
            f"{k + 1:<6} {world.k_d_scale:>5.2f} {world.table_restitution_scale:>7.3f} {rubber:>6.3f} "
            f"{world.racket_bias_deg[0]:>5.1f},{world.racket_bias_deg[1]:>5.1f} {noise:>6.2f} | "
            f"{c['none']['std_y']:>8.4f} {c['xy']['mean_error']:>7.4f} {c['full']['mean_error']:>8.4f} "
            f"{c['full']['std_y']:>8.4f} {summary['noise_floor_std_y']:>6.4f} {summary['model_floor_std_y']:>6.4f}"
            f" {c['full']['hit_rate']:>6.1%}{learnable} | "
            + ("all met" if not failed else "missed: " + ", ".join(failed)),
            flush=True,
        )
    passed = sum(all(r["targets"].values()) for r in rows)
    print(f"worlds meeting every target: {passed} of {len(rows)}")
    if args.json:
        print(json.dumps({"worlds": rows, "passed": passed}))
    return 0


def _changes(args: argparse.Namespace, cfg: Config, balls) -> int:
    """Each change of the world against the unchanged session: how soon the landing is back."""
    ch, learn = cfg.sim.experiment.changes, cfg.strategy.learning
    start = time.perf_counter()
    print(
        f"{cfg.sim.experiment.offline_returns} offline returns, {ch.before_returns} under full compensation, "
        f"then the change and {ch.after_returns} more; memory: half-life {learn.half_life_returns:g} returns, "
        f"follow {learn.follow!r}" + (f" (K {learn.level_gain:g})" if learn.follow == "level" else "")
    )
    print(
        f"{'change':<12} {'first mean err m':>16} {'to < ' + format(100 * ch.back_error_m, 'g') + ' cm':>9}"
        f" {'to spread <= ' + format(ch.back_spread, 'g') + 'x':>17} {'worst after ' + str(ch.drift_settle):>15}"
        f" {'(unchanged)':>11} {'end mean err m':>14} {'end spread x':>12} {'missed':>6}"
    )
    results = run_changes(cfg, balls)
    for r in results:
        f = r.figures
        print(
            f"{r.change:<12} {f['first_mean_error_m']:>16.4f} {_returns(f['returns_to_mean_error']):>9}"
            f" {_returns(f['returns_to_spread']):>17} {f['worst_mean_error_after_settle_m']:>15.4f}"
            f" {f['steady_worst_mean_error_after_settle_m']:>11.4f} {f['end_mean_error_m']:>14.4f}"
            f" {f['end_spread_ratio']:>12.2f} {f['missed']:>6}"
        )
    folder = args.plot or COMPETITIVE_DIR
    folder.mkdir(parents=True, exist_ok=True)
    series = {r.change: (r.errors_m, r.mean_error_m) for r in results}
    (folder / CHANGES_FIGURE).write_bytes(figures.changes(series, ch.back_error_m, ch.mean_window))
    seconds = time.perf_counter() - start
    print(f"{seconds:.0f} s; figure {folder / CHANGES_FIGURE}")
    if args.json:
        print(json.dumps({"changes": {r.change: r.figures for r in results}, "seconds": seconds}))
    return 0


def _returns(k: int | None) -> str:
    return "not back" if k is None else str(k)


def _competitive(args: argparse.Namespace, cfg: Config, balls) -> int:
    """Every policy against every player level: points won per 100 balls and what made them."""
    modes = {m: load_config([config_dir() / "modes" / f"{m}.toml", *args.config], args.set).mode for m in MODES}
    start = time.perf_counter()
    match = cfg.sim.match
    print(
        f"{match.balls} balls of the robot per policy and level, rallies of at most {match.max_rally}, "
        f"seed {match.seed}; no learned correction"
    )
    table = {}
    for level in match.levels:
        player = cfg.sim.opponent.levels.of(level)
        print(
            f"\nplayer {level}: reaction {player.reaction_s:.2f} s, feet {player.foot_speed_mps:.1f} m/s, "
            f"reach {player.reach_forehand_m:.2f}/{player.reach_backhand_m:.2f} m, error {player.error_deg:.1f} deg"
        )
        print(
            f"{'policy':<24} {'balls':>5} {'won/100 [95 % CI]':>19} {'lost/100':>8} {'robot miss':>10} "
            f"{'margin s':>8} {'stroke err m':>12} {'robot rms x, y m':>16}  player: out of reach / late / errors"
        )
        table[level] = {}
        for policy in policies(match, modes["cooperative"], modes["competitive"]):
            row = play_match(cfg, balls, policy, level).row()
            table[level][policy.name] = row
            lo, hi = row["won_ci_95"]
            print(
                f"{policy.name:<24} {row['balls']:>5} {row['won_per_100']:>6.1f} [{lo:>4.1f}, {hi:>4.1f}]"
                f" {row['lost_per_100']:>8.1f} {row['robot_miss_rate']:>10.1%} {row['player_margin_s']:>8.3f}"
                f" {row['player_stroke_error_m']:>12.3f} {_pair(row['robot_rms_error_xy_m']):>16}"
                f"  {row['player_out_of_reach']} / {row['player_late']}"
                f" / {row['player_errors']}",
                flush=True,
            )
    seconds = time.perf_counter() - start
    folder = args.plot or COMPETITIVE_DIR
    folder.mkdir(parents=True, exist_ok=True)
    (folder / COMPETITIVE_FIGURE).write_bytes(figures.points_won(table))
    print(f"\n{seconds:.0f} s; figure {folder / COMPETITIVE_FIGURE}")
    if args.json:
        print(json.dumps({"levels": table, "seconds": seconds}))
    return 0


def _pair(xy: list[float]) -> str:
    return f"{xy[0]:.3f}, {xy[1]:.3f}" if xy else "-"


def plot(result: ExperimentResult, summary: dict, cfg: Config, folder: Path) -> None:
    """The landing scatters, the spreads (summary: the printed one, with the learnable floors) and the error surface."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    target = result.noise_floor.target_yz
    for name, cond in result.conditions.items():
        pts = np.array(cond.landed_yz)
        fig, ax = plt.subplots(figsize=(5, 4))
        ax.scatter(pts[:, 0], pts[:, 1], s=8, alpha=0.6)
        ax.plot(*target, "r+", ms=14, mew=2, label="target")
        ax.set_xlabel("Y [m]")
        ax.set_ylabel("Z [m]")
        ax.set_title(f"landing points, control: {name} (paper Figs. 7, 10, 11)")
        ax.legend(fontsize=8)
        fig.savefig(folder / f"landing_{name}.png", dpi=110, bbox_inches="tight")
        plt.close(fig)
    (folder / "spread.png").write_bytes(figures.spreads(summary))
    learner = result.learner
    table = learner.memory
    v = table.column("v_y", "v_z")
    p, vx = table.column("p_x", "p_z"), table.column("v_x")
    target_xy = table.column("target_x", "target_y")
    gy, gz = np.meshgrid(
        np.linspace(*np.percentile(v[:, 0], [5, 95]), 40), np.linspace(*np.percentile(v[:, 1], [5, 95]), 40)
    )
    med_p, med_vx, med_t = np.median(p, axis=0), float(np.median(vx)), np.median(target_xy, axis=0)
    surface = np.array(
        [
            learner.estimate(
                query(
                    np.array([med_p[0], 0.0, med_p[1]]),
                    np.array([med_vx, a, b]),
                    np.zeros(3),
                    med_t,
                    np.zeros(3),
                    learner.cfg,
                )
            ).dp[1]
            for a, b in zip(gy.ravel(), gz.ravel(), strict=True)
        ]
    ).reshape(gy.shape)
    fig, ax = plt.subplots(figsize=(5, 4))
    mesh = ax.pcolormesh(gy, gz, surface, shading="auto", cmap="coolwarm")
    fig.colorbar(mesh, label="estimated landing error along Y [m]")
    ax.set_xlabel("incoming V_iny [m/s]")
    ax.set_ylabel("incoming V_inz [m/s]")
    ax.set_title("estimated error surface (paper Figs. 8, 9)")
    fig.savefig(folder / "error_surface.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
