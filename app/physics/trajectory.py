"""Event-driven flight: table bounces, the net, the ball leaving the table, a crossing plane.

Between events the ball flies by fixed RK4 steps (flight.py). Within a step where an event
function changes sign (the centre's distance from its contact plane for the table, y for the
net, y - y_plane for a crossing plane)
the exact event time is found by secant iteration on partial RK4 steps, the earliest event of
the step is applied, and the flight goes on from there.

`fly` follows one ball in Python floats; `cross_plane_batch` follows N balls at once in numpy
arrays with the same events (used for batch prediction and the simulator's many rollouts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ttbot.physics.flight import IY, IZ, Coefficients, Gap, components, event_state, event_time, rk4_step, state_of
from ttbot.physics.model import BallState, PhysicsParams
from ttbot.physics.table import bounce, contact_gap, hits_net, on_table

End = Literal["plane", "landed", "net", "off_table", "timeout", "time"]
END_CODES: tuple[End, ...] = ("plane", "landed", "net", "off_table", "timeout", "time")
_CODE = {name: i for i, name in enumerate(END_CODES)}


@dataclass(frozen=True)
class Stop:
    """When a flight ends, besides the net, leaving the table and the time limit.

    plane_y: end at the crossing of the plane y = plane_y [m] (None: no such plane).
    bounces_allowed: table bounces the ball may make; the next table contact ends the flight
        with "landed" (0: end at the first contact, the landing point of a return).
    """

    plane_y: float | None = None
    bounces_allowed: int = 0
    until_t: float | None = None  # end with "time" at this time [s] (a tracker's next frame)
    net: bool = True  # False: fly through the net (the model's smooth map to the table plane)


@dataclass(frozen=True)
class Flight:
    """How a flight ended, the ball at that moment, and the ball at each bounce it made.

    For "landed" the state is the ball touching the table (z = radius), before it rebounds.
    Bounce states hold the incoming (pre-bounce) velocity and spin.
    """

    end: End
    state: BallState
    bounces: tuple[BallState, ...] = field(default=())


NET = Gap.plane_y(0.0)


def _on_surface(s, gap: Gap):
    """The state moved along the table's normal onto the contact plane (exactly touching: the
    bounce is not found again, and an estimate a little inside the table is put on it)."""
    d = gap.of(s)
    return (s[0] - d * gap.ax, s[1] - d * gap.ay, s[2] - d * gap.az, *s[3:])


def fly(state: BallState, physics: PhysicsParams, stop: Stop) -> Flight:
    """Follow one ball from `state` until an end event."""
    ball, table = physics.ball, physics.table
    c = Coefficients.of(ball)
    table_gap = contact_gap(table, ball)
    s, t = components(state), state.t
    t_end = state.t + physics.integration.max_flight_s
    bounces: list[BallState] = []
    plane = stop.plane_y
    if stop.until_t is not None:
        t_end = min(t_end, stop.until_t)
    if table_gap.of(s) < 0.0 and table_gap.rate(s) < 0.0 and on_table(s[0], s[IY], table):
        # the state starts in contact with the table (an estimate a little below the surface):
        # the ball is bouncing now, not flying through the table
        s = _on_surface(s, table_gap)
        contact = state_of(t, s)
        if len(bounces) >= stop.bounces_allowed:
            return Flight("landed", contact, ())
        bounces.append(contact)
        v_out, w_out = bounce(contact.v, contact.w, table, ball)
        s = (*s[0:3], *map(float, v_out), *map(float, w_out))
    while t < t_end:
        h = min(physics.integration.dt_s, t_end - t)
        s1 = rk4_step(s, h, c)
        tau, kind, gap = math.inf, "", table_gap
        if table_gap.of(s) >= 0.0 > table_gap.of(s1):
            tau, kind = event_time(s, s1, h, table_gap), "table"
        if stop.net and s[IY] * s1[IY] < 0.0:
            tau_net = event_time(s, s1, h, NET)
            if tau_net < tau:
                tau, kind, gap = tau_net, "net", NET
        if plane is not None and (s[IY] - plane) * (s1[IY] - plane) < 0.0:
            crossing = Gap.plane_y(plane)
            tau_plane = event_time(s, s1, h, crossing)
            if tau_plane < tau:
                tau, kind, gap = tau_plane, "plane", crossing
        if not kind:
            s, t = s1, t + h
            continue
        tau, se = event_state(s, tau, gap, c)
        te = t + tau
        if kind == "plane":
            return Flight("plane", state_of(te, se), tuple(bounces))
        if kind == "net":
            if hits_net(se[0], se[IZ], table, ball):
                return Flight("net", state_of(te, se), tuple(bounces))
            s, t = (se[0], 0.0, *se[2:]), te  # exactly on the net plane: the crossing is not seen twice
            continue
        contact = state_of(te, se)
        if not on_table(se[0], se[IY], table):
            return Flight("off_table", contact, tuple(bounces))
        if len(bounces) >= stop.bounces_allowed:
            return Flight("landed", contact, tuple(bounces))
        bounces.append(contact)
        v_out, w_out = bounce(contact.v, contact.w, table, ball)
        s, t = (*_on_surface(se, table_gap)[0:3], *map(float, v_out), *map(float, w_out)), te
    end: End = "time" if stop.until_t is not None and t >= stop.until_t - 1e-12 else "timeout"
    return Flight(end, state_of(t, s), tuple(bounces))


@dataclass(frozen=True)
class BatchFlight:
    """End of N flights: end code index into END_CODES, time [s], and state (N, 9): p, v, w."""

    end: np.ndarray  # (N,) int, index into END_CODES
    t: np.ndarray  # (N,) s
    s: np.ndarray  # (N, 9): x, y, z, vx, vy, vz, wx, wy, wz at the end event
    bounces: np.ndarray  # (N,) int, bounces made

    def ended(self, end: End) -> np.ndarray:
        return self.end == END_CODES.index(end)


def cross_plane_batch(
    p: np.ndarray, v: np.ndarray, w: np.ndarray, t0: float, physics: PhysicsParams, stop: Stop
) -> BatchFlight:
    """`fly` for N balls at once: p, v, w of shape (N, 3) at time t0 [s], vectorised.

    Every ball of the working set takes the same RK4 step; the few with an event in that step
    are moved to their event time instead and handled, so balls keep their own clocks. A ball
    that ends is written to the result at once.
    """
    c = Coefficients.of(physics.ball)
    table_gap = contact_gap(physics.table, physics.ball)
    h = physics.integration.dt_s
    n = len(p)
    out = BatchFlight(
        end=np.full(n, END_CODES.index("timeout")),
        t=np.full(n, float(t0)),
        s=np.concatenate([p, v, w], axis=1).astype(float),
        bounces=np.zeros(n, int),
    )
    work = _Work(np.arange(n), list(out.s.T.copy()), out.t.copy(), out.bounces.copy(), np.ones(n, bool))
    _start_in_contact(work, out, stop, physics)
    t_end = float(t0) + physics.integration.max_flight_s
    py = stop.plane_y
    while work.rows.size:
        s, s1 = work.s, rk4_step(tuple(work.s), h, c)
        table_hit = (table_gap.of(s) >= 0.0) & (table_gap.of(s1) < 0.0)
        net_pass = s[IY] * s1[IY] < 0.0
        plane_pass = (s[IY] - py) * (s1[IY] - py) < 0.0 if py is not None else np.zeros_like(net_pass)
        idx = np.flatnonzero(work.alive & (table_hit | net_pass | plane_pass))
        a = tuple(x[idx] for x in s)
        b = tuple(x[idx] for x in s1)
        t_start = work.t[idx]
        work.s, work.t = list(s1), work.t + h
        ended = np.zeros(work.rows.size, bool)
        if idx.size:
            masks = (table_hit[idx], net_pass[idx], plane_pass[idx])
            ended[idx] = _handle_events(idx, a, b, t_start, masks, work, out, stop, physics)
        late = work.alive & ~ended & (work.t >= t_end)
        if late.any():
            out.s[work.rows[late]] = np.stack([x[late] for x in work.s], axis=1)
            out.t[work.rows[late]], out.bounces[work.rows[late]] = work.t[late], work.bounces[late]
        work.keep(~(ended | late))
    return out


def _start_in_contact(work: _Work, out: BatchFlight, stop: Stop, physics: PhysicsParams) -> None:
    """Balls that start a little inside the table, moving down, bounce now (as in `fly`)."""
    ball, table = physics.ball, physics.table
    s = work.s
    gap = contact_gap(table, ball)
    inside = (gap.of(s) < 0.0) & (gap.rate(s) < 0.0) & on_table(s[0], s[IY], table)
    if not inside.any():
        return
    _put_on_surface(s, inside, gap)
    if stop.bounces_allowed == 0:
        out.end[inside] = END_CODES.index("landed")
        out.s[inside] = np.stack([x[inside] for x in s], axis=1)
        work.alive &= ~inside
        return
    v_out, w_out = bounce(np.stack(s[3:6], axis=1)[inside], np.stack(s[6:9], axis=1)[inside], table, ball)
    for k in range(3):
        s[3 + k][inside], s[6 + k][inside] = v_out[:, k], w_out[:, k]
    work.bounces[inside] += 1


def _put_on_surface(s: list[np.ndarray], rows: np.ndarray, gap: Gap) -> None:
    """`_on_surface` in place for the balls `rows` of the components s."""
    d = gap.of(s)[rows]
    for k, a in enumerate((gap.ax, gap.ay, gap.az)):
        s[k][rows] -= d * a


@dataclass
class _Work:
    """The working set: indices into the result, components, clocks, bounces, still flying.

    Balls that ended stay in the arrays (stepped but ignored) until half have ended: then the
    set is compacted, since numpy's cost is per call and a copy only pays when it halves them.
    """

    rows: np.ndarray
    s: list[np.ndarray]
    t: np.ndarray
    bounces: np.ndarray
    alive: np.ndarray

    def keep(self, alive: np.ndarray) -> None:
        self.alive &= alive
        if 2 * np.count_nonzero(self.alive) <= self.alive.size:
            keep = self.alive
            self.rows, self.t, self.bounces = self.rows[keep], self.t[keep], self.bounces[keep]
            self.s = [x[keep] for x in self.s]
            self.alive = np.ones(self.rows.size, bool)


def _handle_events(idx, a, b, t_start, masks, work: _Work, out: BatchFlight, stop: Stop, physics) -> np.ndarray:
    """Move the balls idx (states a -> b over one step) to their earliest event and apply it.

    Returns which of them ended; their final state goes into `out`.
    """
    ball, table = physics.ball, physics.table
    c = Coefficients.of(ball)
    h = physics.integration.dt_s
    table_gap = contact_gap(table, ball)
    table_hit, net_pass, plane_pass = masks
    tau = np.full(idx.size, np.inf)
    kind = np.zeros(idx.size, int)  # 1 table, 2 net, 3 plane
    with np.errstate(divide="ignore", invalid="ignore"):
        if table_hit.any():
            tau = np.where(table_hit, event_time(a, b, h, table_gap), np.inf)
            kind[table_hit] = 1
        for k, mask, target in ((2, net_pass, 0.0), (3, plane_pass, stop.plane_y)):
            if mask.any():
                tk = event_time(a, b, h, Gap.plane_y(target))
                earlier = mask & (tk < tau)
                tau[earlier], kind[earlier] = tk[earlier], k
    on_table_plane = kind == 1
    gaps = Gap(
        np.where(on_table_plane, table_gap.ax, 0.0),
        np.where(on_table_plane, table_gap.ay, 1.0),
        np.where(on_table_plane, table_gap.az, 0.0),
        np.where(on_table_plane, table_gap.b, np.where(kind == 3, stop.plane_y or 0.0, 0.0)),
    )
    tau, se_polished = event_state(a, tau, gaps, c)
    se = list(se_polished)  # fresh arrays: safe to edit in place
    x, y, z = se[0], se[IY], se[IZ]
    code = _CODE
    finish = np.full(idx.size, -1)
    finish[kind == 3] = code["plane"]
    net = kind == 2
    finish[net & hits_net(x, z, table, ball)] = code["net"]
    se[IY][net] = 0.0  # exactly on the net plane: the crossing is not seen twice
    contact = kind == 1
    off = contact & ~on_table(x, y, table)
    finish[off] = code["off_table"]
    landed = contact & ~off & (work.bounces[idx] >= stop.bounces_allowed)
    finish[landed] = code["landed"]
    rebound = contact & ~off & ~landed
    if rebound.any():
        v_out, w_out = bounce(np.stack(se[3:6], axis=1)[rebound], np.stack(se[6:9], axis=1)[rebound], table, ball)
        _put_on_surface(se, rebound, table_gap)
        for k in range(3):
            se[3 + k][rebound], se[6 + k][rebound] = v_out[:, k], w_out[:, k]
        work.bounces[idx[rebound]] += 1
    for k in range(9):
        work.s[k][idx] = se[k]
    work.t[idx] = t_start + tau
    done = finish >= 0
    rows = work.rows[idx[done]]
    out.end[rows], out.t[rows], out.bounces[rows] = finish[done], work.t[idx[done]], work.bounces[idx[done]]
    out.s[rows] = np.stack([x[done] for x in se], axis=1)
    return done


def sample_batch(s0: np.ndarray, times: np.ndarray, physics: PhysicsParams) -> np.ndarray:
    """Positions (N, M, 3) of N balls at their sample times, through the table bounces.

    s0 (N, 9): p, v, w of each ball at its times[:, 0] [s]; times (N, M): each ball's sample
    times, not decreasing (repeat the last one to pad a shorter row). Each ball goes from
    sample to sample in one RK4 step (or several, for samples further apart than the model's
    step), and a ball whose step meets the table over the playing surface is moved to the
    contact, bounced and flown the rest of the step, as `fly` does. No net, no end: what a
    fit of the model to recorded flights needs.
    """
    ball, table = physics.ball, physics.table
    c = Coefficients.of(ball)
    gap = contact_gap(table, ball)
    s = list(np.asarray(s0, float).T.copy())
    n, m = times.shape
    out = np.empty((n, m, 3))
    out[:, 0] = np.stack(s[0:3], axis=1)
    for j in range(1, m):
        interval = times[:, j] - times[:, j - 1]
        steps = max(1, int(np.ceil(float(interval.max()) / physics.integration.dt_s - 1e-9)))
        for _ in range(steps):
            s = _sample_step(s, interval / steps, c, gap, physics)
        out[:, j] = np.stack(s[0:3], axis=1)
    return out


def _sample_step(s: list[np.ndarray], h: np.ndarray, c: Coefficients, gap: Gap, physics: PhysicsParams):
    """One RK4 step of length h (per ball) with the table bounce inside it."""
    s1 = list(rk4_step(tuple(s), h, c))
    hit = (gap.of(s) >= 0.0) & (gap.of(s1) < 0.0) & (h > 0.0)
    idx = np.flatnonzero(hit)
    if not idx.size:
        return s1
    a = tuple(x[idx] for x in s)
    b = tuple(x[idx] for x in s1)
    with np.errstate(divide="ignore", invalid="ignore"):
        tau, se = event_state(a, event_time(a, b, h[idx], gap), gap, c)
    se = [np.array(x, float) for x in se]
    table = on_table(se[0], se[IY], physics.table)
    if table.any():
        rows = np.flatnonzero(table)
        v_out, w_out = bounce(
            np.stack(se[3:6], axis=1)[rows], np.stack(se[6:9], axis=1)[rows], physics.table, physics.ball
        )
        _put_on_surface(se, rows, gap)
        for k in range(3):
            se[3 + k][rows], se[6 + k][rows] = v_out[:, k], w_out[:, k]
        rest = tuple(x[rows] for x in se)
        after = rk4_step(rest, h[idx][rows] - tau[rows], c)
        for k in range(9):
            s1[k][idx[rows]] = after[k]
    return s1
