"""`ttbot posture`: the waiting posture by grid search over the paper's joint box."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ttbot.arm.kinematics import ArmModel
from ttbot.arm.posture import PostureResult, search
from ttbot.config import config_dir
from ttbot.settings import Config


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("posture", parents=[common], help="search the waiting posture (manipulability)")
    p.add_argument("--no-penalty", action="store_true", help="plain manipulability, no joint-limit penalty")
    p.add_argument("--step", type=float, metavar="DEG", help="grid step [deg] (default: posture.step_deg)")
    p.add_argument("--json", action="store_true", help="one JSON object on the last line")
    p.add_argument("--plot", type=Path, metavar="PNG", help="best manipulability per racket position cell (Fig. 2)")
    return {"posture": run}


def run(args: argparse.Namespace, cfg: Config) -> int:
    arm = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())
    res = search(arm, cfg.posture, penalised=not args.no_penalty, step_deg=args.step)
    optimum = [round(float(d), 3) for d in np.degrees(res.q)]
    centre, normal = arm.racket(res.q)
    if args.plot:
        plot(res, args.plot)
    if args.json:
        print(
            json.dumps(
                {
                    "optimum_deg": optimum,
                    "manipulability": res.manipulability,
                    "configurations": res.configurations,
                    "seconds": res.seconds,
                }
            )
        )
    else:
        kind = "manipulability" if args.no_penalty else "penalised manipulability"
        print(f"{res.configurations} configurations in {res.seconds:.3f} s; best {kind} {res.manipulability:.5f}")
        print(f"optimum (deg): {optimum}")
        print(f"racket centre (world) {np.round(centre, 3).tolist()} m, face normal {np.round(normal, 3).tolist()}")
    return 0


def plot(res: PostureResult, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xz = res.centres[..., [0, 2]].reshape(-1, 2)
    m = res.values.reshape(-1)
    bins = 30
    lo, hi = xz.min(axis=0), xz.max(axis=0)
    cell = np.clip(((xz - lo) / (hi - lo + 1e-12) * bins).astype(int), 0, bins - 1)
    best = np.full((bins, bins), np.nan)
    for (i, j), v in zip(cell, m, strict=True):
        if not v <= best[j, i]:
            best[j, i] = v
    fig, ax = plt.subplots(figsize=(6, 4.5))
    image = ax.imshow(best, origin="lower", extent=(lo[0], hi[0], lo[1], hi[1]), aspect="auto", cmap="viridis")
    fig.colorbar(image, label="best manipulability in the cell")
    ax.set_xlabel("racket centre x (across the table) [m]")
    ax.set_ylabel("racket centre z (height) [m]")
    ax.set_title("Manipulability over the joint box (paper Fig. 2)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
