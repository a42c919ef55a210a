"""`ttbot bench`: named benchmark cases, warm-up, repeated runs, median and p90.

A case (tools/bench_case.py) is a setup function taking the config and returning the callable
to time (one operation per call). Cases are named by area ("physics.plane_crossing"); each
area's bench_* module lists its cases in CASES, and all_cases() here collects them. Speed
targets are checked here, never in timed tests.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ttbot.settings import Config
from ttbot.tools.bench_case import Case


def all_cases() -> list[Case]:
    """Every area's cases. Their modules are imported here, when the bench runs: every command imports this one."""
    from ttbot.tools import (
        bench_arm,
        bench_bus,
        bench_perception,
        bench_physics,
        bench_strategy,
        bench_system,
        bench_tracking,
        bench_view,
    )

    return [
        *bench_physics.CASES,
        *bench_strategy.CASES,
        *bench_perception.CASES,
        *bench_tracking.CASES,
        *bench_arm.CASES,
        *bench_bus.CASES,
        *bench_system.CASES,
        *bench_view.CASES,
    ]


@dataclass(frozen=True)
class Result:
    median_s: float
    p90_s: float
    runs: int


def measure(fn: Callable[[], object], min_runs: int, budget_s: float, warmup: int = 3) -> Result:
    """Time fn one call at a time: warm-up calls, then at least min_runs calls or budget_s."""
    for _ in range(warmup):
        fn()
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < min_runs or (time.perf_counter() - start < budget_s and len(times) < 100_000):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    arr = np.array(times)
    return Result(float(np.median(arr)), float(np.percentile(arr, 90)), len(times))


def machine() -> dict:
    return {
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "platform": platform.platform(),
    }


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("bench", parents=[common], help="run the benchmarks")
    p.add_argument(
        "--case",
        action="append",
        default=[],
        metavar="PREFIX",
        help="only the cases whose name starts with PREFIX (repeatable)",
    )
    p.add_argument("--runs", type=int, default=20, help="at least this many timed calls per case")
    p.add_argument("--budget", type=float, default=2.0, metavar="S", help="time per case [s]")
    p.add_argument("--json", action="store_true", help="one JSON object on the last line")
    return {"bench": run}


def run(args: argparse.Namespace, cfg: Config) -> int:
    cases = [c for c in all_cases() if not args.case or any(c.name.startswith(p) for p in args.case)]
    results: dict[str, dict] = {}
    for case in cases:
        if case.setup is None:
            results[case.name] = {}
            target = f"  (target p99 {case.target_s * 1e3:g} ms)" if case.target_s else ""
            print(f"{case.name:<28} figures only{target}", flush=True)
        else:
            res = measure(case.setup(cfg), args.runs, args.budget)
            results[case.name] = {"median_s": res.median_s, "p90_s": res.p90_s, "runs": res.runs}
            target = f"  (target median {case.target_s * 1e3:g} ms)" if case.target_s else ""
            print(
                f"{case.name:<28} median {res.median_s * 1e3:9.4f} ms  p90 {res.p90_s * 1e3:9.4f} ms"
                f"  runs {res.runs:6d}{target}",
                flush=True,
            )
        if case.figures is not None:
            results[case.name]["figures"] = case.figures(cfg)
            print(f"{'':<28} {json.dumps(results[case.name]['figures'])}", flush=True)
    if args.json:
        print(json.dumps({"machine": machine(), "cases": results}))
    return 0
