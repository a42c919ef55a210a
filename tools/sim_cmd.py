"""`ttbot sim`: the main job on the built-in physics stub.

Until the services exist this runs the one-ball physics demo (app/sim/one_ball.py) on real
incoming balls: predict P_rein, plan a return to the opponent's comfortable point, strike,
land, and summarise the landing errors.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from app.config import Config
from app.sim.ball_states import load_ball_states, shared_data_dir
from app.sim.one_ball import play_one_ball
from app.strategy.planner import Planner


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("sim", parents=[common], help="run the robot on the built-in physics stub")
    p.add_argument("--balls", type=int, default=10, help="incoming balls to return")
    p.add_argument("--mode", choices=["cooperative", "competitive"], help="mode overlay")
    p.add_argument("--json", action="store_true", help="one JSON object on the last line")
    return {"sim": run}


def run(args: argparse.Namespace, cfg: Config) -> int:
    balls = load_ball_states(shared_data_dir(cfg.paths) / cfg.sim.ball_states)
    if cfg.sim.incoming_only:
        balls = balls.towards_robot()
    rng = np.random.default_rng(cfg.sim.seed)
    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing)  # no learning: the world is the model
    errors, returned = [], 0
    for k, i in enumerate(rng.choice(len(balls), size=args.balls, replace=False)):
        out = play_one_ball(balls.state(int(i)), planner, cfg)
        if out.refusal:
            line = f"ball {k:3d} (id {balls.ids[i]}): no return: {out.refusal}"
        else:
            returned += out.end == "landed" and out.landed is not None and out.landed.p[1] > 0
            errors.append(out.error_m)
            sol, rk = out.plan.solution, out.plan.racket
            line = (
                f"ball {k:3d} (id {balls.ids[i]}, Cid {out.plan.cid:.3f}): P_rein t={out.p_rein.t:.3f}s "
                f"p=({out.p_rein.p[0]:+.3f},{out.p_rein.p[1]:+.3f},{out.p_rein.p[2]:+.3f}) "
                f"|v_out|={np.linalg.norm(sol.v_out):.2f} m/s racket {rk.speed:.2f} m/s "
                f"-> {out.end} at ({out.landed.p[0]:+.3f},{out.landed.p[1]:+.3f}) "
                f"error {out.error_m * 1e3:.3f} mm, net clearance {sol.net_clearance_m:.3f} m"
            )
        if not args.json:
            print(line)
    err = np.array([e for e in errors if np.isfinite(e)])
    summary = {
        "incoming": args.balls,
        "returned": int(returned),
        "return_rate": returned / args.balls if args.balls else 0.0,
        "landing_error_mean": float(err.mean()) if err.size else None,
        "landing_error_max": float(err.max()) if err.size else None,
        "mode": cfg.mode.name,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"{returned}/{args.balls} balls returned onto the opponent's half; "
            f"landing error mean {summary['landing_error_mean']} m (nominal model: the world is the model)"
        )
    return 0
