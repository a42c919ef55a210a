"""`ttbot designate`, `ttbot cid`, `ttbot region fit`: the landing-point designation tools."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np
import tomli_w

from ttbot.errors import ConfigError, Described
from ttbot.settings import Config
from ttbot.strategy.designation import to_world
from ttbot.strategy.planner import Planner
from ttbot.strategy.region import LandingRegion
from ttbot.strategy.region_fit import fit_region


def register(sub, common: argparse.ArgumentParser) -> dict:
    d = sub.add_parser("designate", parents=[common], help="the landing point for a competitiveness index")
    d.add_argument("--cid", type=float, required=True, help="wanted index, in [1/e, 1]")
    d.add_argument("--json", action="store_true")
    c = sub.add_parser("cid", parents=[common], help="the competitiveness index of a landing point")
    c.add_argument("y", type=float, metavar="Y", help="landing frame Y [m]")
    c.add_argument("z", type=float, metavar="Z", help="landing frame Z [m]")
    c.add_argument("--json", action="store_true")
    r = sub.add_parser("region", help="the landing region")
    actions = r.add_subparsers(dest="action", required=True, metavar="ACTION")
    f = actions.add_parser("fit", parents=[common], help="fit the region to observed landing points (CSV)")
    f.add_argument("file", type=Path, help="CSV with a header Y,Z (landing frame) or x,y (world) [m]")
    f.add_argument("--coverage", type=float, default=0.97, help="share of the points the region holds")
    f.add_argument("--plot", type=Path, metavar="PNG", help="write a plot like the paper's Fig. 6")
    return {"designate": designate_cmd, "cid": cid_cmd, "region fit": region_fit_cmd}


def designate_cmd(args: argparse.Namespace, cfg: Config) -> int:
    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing)
    cid, yz = planner.target(cfg.mode, args.cid, None)
    world = to_world(cfg.frames.landing, yz)
    if args.json:
        print(json.dumps({"cid": cid, "landing_frame": [float(yz[0]), float(yz[1])], "world": world.tolist()}))
    else:
        print(
            f"Cid {cid:.4f}: landing frame (Y, Z) = ({yz[0]:.3f}, {yz[1]:.3f}) m, "
            f"world (x, y, z) = ({world[0]:.3f}, {world[1]:.3f}, {world[2]:.3f}) m"
        )
    return 0


def cid_cmd(args: argparse.Namespace, cfg: Config) -> int:
    region = LandingRegion.of(cfg.strategy.region)
    point = np.array([args.y, args.z])
    inside = bool(region.contains(point))
    cid = float(region.cid(point)) if inside else None
    if args.json:
        print(json.dumps({"cid": cid, "landing_frame": [args.y, args.z], "inside": inside}))
    elif inside:
        print(f"Cid({args.y:.3f}, {args.z:.3f}) = {cid:.4f}")
    else:
        print(f"({args.y:.3f}, {args.z:.3f}) is outside the landing region: no index")
    return 0


def read_points(path: Path, cfg: Config) -> np.ndarray:
    """Landing points (Y, Z) in the landing frame from a CSV with header Y,Z or x,y."""
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        keys = set(rows[0]) if rows else set()
        if {"Y", "Z"} <= keys:
            return np.array([[float(r["Y"]), float(r["Z"])] for r in rows])
        if {"x", "y"} <= keys:
            world = np.array([[float(r["x"]), float(r["y"]), 0.0] for r in rows])
            return cfg.frames.landing.from_world(world)[:, 1:]
    except FileNotFoundError:
        raise ConfigError(str(path), "", "an existing CSV file", "no such file") from None
    except IsADirectoryError:
        raise ConfigError(str(path), "", "a CSV file", Described("a folder")) from None
    except OSError as err:
        raise ConfigError(str(path), "", "a readable CSV file", Described(err.strerror or str(err))) from None
    except UnicodeDecodeError as err:
        found = Described(f"a byte 0x{err.object[err.start]:02x} at {err.start}")
        raise ConfigError(str(path), "", "CSV text (UTF-8)", found) from None
    except (ValueError, KeyError, TypeError, csv.Error) as err:
        raise ConfigError(str(path), "", "numbers in every row", str(err)) from None
    raise ConfigError(str(path), "", "a header Y,Z or x,y", ",".join(sorted(keys)) or "an empty file")


def region_fit_cmd(args: argparse.Namespace, cfg: Config) -> int:
    if not 0.0 < args.coverage <= 1.0:
        raise ConfigError("--coverage", "", "a share in (0, 1]", args.coverage)
    points = read_points(args.file, cfg)
    try:
        fit = fit_region(points, args.coverage)
    except ValueError as err:
        raise ConfigError(str(args.file), "", str(err), Described(f"{len(points)} points that are not")) from None
    table = {
        "strategy": {
            "region": {
                "vertices_yz_m": [[round(float(y), 4), round(float(z), 4)] for y, z in fit.vertices],
                "comfort_yz_m": [round(float(fit.p_oo[0]), 4), round(float(fit.p_oo[1]), 4)],
                "apex_height": cfg.strategy.region.apex_height,
            }
        }
    }
    print(f"# {len(fit.vertices)} vertices holding {fit.coverage:.1%} of {len(points)} points, area {fit.area:.3f} m^2")
    print(tomli_w.dumps(table), end="")
    if args.plot:
        plot_region(points, fit, args.plot)
    return 0


def plot_region(points: np.ndarray, fit, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.scatter(points[:, 0], points[:, 1], s=6, alpha=0.5, label="landing points")
    ring = np.vstack([fit.vertices, fit.vertices[:1]])
    ax.plot(ring[:, 0], ring[:, 1], "r-", label=f"region ({fit.coverage:.0%})")
    ax.plot(*fit.p_oo, "k*", ms=12, label="P_OO")
    ax.set_xlabel("Y [m]")
    ax.set_ylabel("Z [m]")
    ax.set_aspect("equal")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Landing region (paper Fig. 6)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
