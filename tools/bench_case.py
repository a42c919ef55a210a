"""A benchmark case of `ttbot bench` (tools/bench.py): its name, the setup that returns what to
time, its speed target and its accuracy figures. Each area's bench_* module lists its cases."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from ttbot.settings import Config

Setup = Callable[[Config], Callable[[], object]]


@dataclass(frozen=True)
class Case:
    name: str
    setup: Setup | None  # None: a case of figures only (measured elsewhere, e.g. across processes)
    target_s: float | None = None  # the median (or, for a figures-only case, the p99) the issue asks for
    figures: Callable[[Config], dict] | None = None  # accuracy figures reported with the case
