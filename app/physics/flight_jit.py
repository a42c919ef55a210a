"""flight.rk4_run compiled by numba for the planner's rollouts: the same function, the same bits.

The model's equations have one source, flight.rk4_run (its docstring says what it integrates);
numba.njit wraps that Python function without fastmath, so no reassociation, no fused
multiply-adds, and the answer is the Python float path's to the bit (tests/physics/test_flight_jit.py
compares both on 8,000 random rollouts; 100,000 agreed when it was written). One thing more is
needed for that: a float's `x ** 0.5` in Python is libm's pow, and numba's `**` is LLVM's pow
intrinsic, which LLVM turns into sqrt for the exponent 0.5 even without fastmath; the two round
differently in about 1 call of 1,200 (the last bit), so 13 of 20,000 random rollouts differed.
Here float64 ** float64 calls libm's pow (an ordinary call LLVM leaves alone), in every numba
function of the process: only this one. A rollout costs 4 us so (2.7 us with sqrt) against 26-37 us in Python.

Only a Planner imports this module (when it is made, not when ttbot.strategy.planner is
imported): numba costs 0.4-0.6 s of import and 100 MB resident (32 MB private), paid by the
processes that plan (the strategy service, the experiment and its workers, the commands that
plan, the simulated opponent of reachable_only), not by the other commands nor the zygote.
Both signatures a shot calls (with the net's plane, without) are compiled when this module is
imported, so no request compiles; numba's cache (cache=True) keeps the machine code between
processes: 1.1-1.4 s to compile without it, 0.1 s to load it (the strategy service's first
plan 1.0-1.2 s after its exec with the cache, 1.8 s without; forked by the zygote 0.6 s and
1.4 s, against 0.7-0.9 s and 0.02 s before numba). The cache's folder: numba's
$NUMBA_CACHE_DIR if set, else systemd's $STATE_DIRECTORY/numba (the unit's package folder is
read-only), else numba's own choice (__pycache__ beside flight.py if writable, else
~/.cache/numba); where none is writable the kernel is compiled in each process. A cache entry
is keyed by flight.py's content, not this file's: a change of _libm_pow here needs the cache
emptied (the bit test fails on a stale one).
"""

from __future__ import annotations

import operator
import os

import numba
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import lower_builtin

from ttbot.physics.flight import Coefficients, rk4_run

CACHE_SUBDIR = "numba"  # the cache's folder under systemd's state folder

if not numba.config.CACHE_DIR and os.environ.get("STATE_DIRECTORY"):
    numba.config.CACHE_DIR = os.path.join(os.environ["STATE_DIRECTORY"].split(":")[0], CACHE_SUBDIR)


@lower_builtin(operator.pow, types.float64, types.float64)  # more specific than numba's (Float, Float): it wins
def _libm_pow(context, builder, sig, args):
    """x ** y as CPython computes a float's power: libm's pow (not the intrinsic LLVM makes sqrt of)."""
    double = ir.DoubleType()
    return builder.call(
        cgutils.get_or_insert_function(builder.module, ir.FunctionType(double, [double, double]), "pow"), args
    )


_SIGNATURES = [
    (
        types.UniTuple(types.float64, 9),
        types.float64,
        types.intp,
        numba.typeof(Coefficients(0.0, 0.0, 0.0, 0.0, 0.0)),
        plane,
    )
    for plane in (types.float64, types.none)  # a shot's rollout: across the net's plane y = 0, or without a plane
]

try:  # flight.rk4_run: RK4 of Nakashima et al. 2010, eq. 1, with a saturating lift
    rk4_run_compiled = numba.njit(_SIGNATURES, cache=True)(rk4_run)
except RuntimeError:  # numba found no cache folder it can write
    rk4_run_compiled = numba.njit(_SIGNATURES)(rk4_run)
