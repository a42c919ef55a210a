"""The table's surface plane (and its restitution) of a set-up, from recorded bounces.

Each contact found in the recordings (contacts.py) gives the ball's centre where it touched
the table; one radius below it is a point of the surface. The surface is the plane
z = z0 + s_x x + s_y y through those points, fitted robustly: least squares, then the points
further than 3.5 robust standard deviations (1.4826 MAD) from the plane are rejected and the
plane fitted again, until no more are rejected. A slope is kept only where the contacts span
at least MIN_SPAN_M of the table in that direction and it is at least three standard errors
from zero; else the surface is taken level that way (a level plane's height is then the
median of the points). The restitution is the median of -v_z,out / v_z,in (the vertical is the
normal to well within a degree; Nakashima et al. 2010: the normal rebound does not depend on
the spin), of the contacts kept.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np

from ttbot.physics.model import TableParams
from ttbot.tracking.contacts import Contact, find_contacts
from ttbot.tracking.recorded import Recorded

REJECT_MAD = 3.5  # robust standard deviations from the fit beyond which a contact is an outlier
MAD_SIGMA = 1.4826  # a normal distribution's standard deviation per median absolute deviation
MIN_SPAN_M = 0.8  # contacts spread less than this in x or y do not show a slope that way [m]
MIN_CONTACTS = 3
NO_NET_SHARE = 0.1  # more than this share of the flights (and at least 3) under the tape: no net
MAX_ROUNDS = 20


@dataclass(frozen=True)
class SurfaceFit:
    """The fitted surface plane z = z0_m + slope[0] x + slope[1] y and what it rests on."""

    z0_m: float
    slope: tuple[float, float]  # dz/dx, dz/dy (0 where not shown)
    slope_se: tuple[float | None, float | None]  # standard errors of the fitted slopes (None: not fitted)
    residual_m: float  # robust standard deviation of the kept points about the plane
    contacts: int  # contacts found
    rejected: int  # of which outliers
    restitution: float | None  # median normal restitution of the kept bounces
    restitution_spread: float | None  # its robust standard deviation
    below_net: int = 0  # flights whose centre crossed the net's plane lower than the tape could let it
    net_crossings: int = 0  # flights that crossed the net's plane


def _robust(values: np.ndarray) -> tuple[float, float]:
    med = float(np.median(values))
    return med, MAD_SIGMA * float(np.median(np.abs(values - med)))


def _fit(xy: np.ndarray, z: np.ndarray, free: tuple[bool, bool]):
    """Least-squares plane with the slopes `free`; (coefficients z0, sx, sy, their standard errors)."""
    cols = [np.ones(len(z))] + [xy[:, k] for k in range(2) if free[k]]
    design = np.column_stack(cols)
    if not any(free):
        coef = np.array([np.median(z)])
        se = np.array([np.nan])
    else:
        coef, *_ = np.linalg.lstsq(design, z, rcond=None)
        dof = max(len(z) - design.shape[1], 1)
        sigma2 = float(np.sum((z - design @ coef) ** 2)) / dof
        se = np.sqrt(np.diag(np.linalg.pinv(design.T @ design)) * sigma2)
    full, full_se, k = [float(coef[0])], [None, None], 1
    for axis in range(2):
        if free[axis]:
            full.append(float(coef[k]))
            full_se[axis] = float(se[k])
            k += 1
        else:
            full.append(0.0)
    return full, tuple(full_se)


def fit_surface(contacts: list[Contact], radius_m: float) -> SurfaceFit | None:
    """The surface plane through the contacts one radius below the ball's centre; None if
    fewer than MIN_CONTACTS contacts."""
    if len(contacts) < MIN_CONTACTS:
        return None
    xy = np.array([c.p[0:2] for c in contacts])
    z = np.array([c.p[2] for c in contacts]) - radius_m
    free = tuple(bool(np.ptp(xy[:, k]) >= MIN_SPAN_M and len(z) >= 10) for k in range(2))
    keep = np.ones(len(z), bool)
    for _ in range(MAX_ROUNDS):
        coef, se = _fit(xy[keep], z[keep], free)
        resid = z - (coef[0] + coef[1] * xy[:, 0] + coef[2] * xy[:, 1])
        _, spread = _robust(resid[keep])
        new = np.abs(resid - np.median(resid[keep])) <= REJECT_MAD * max(spread, 1e-4)
        shown = tuple(free[k] and abs(coef[1 + k]) >= 3.0 * (se[k] or np.inf) for k in range(2))
        if np.array_equal(new, keep) and shown == free:
            break
        keep, free = new, shown
    e = np.array([-(c.v_out[2] / c.v_in[2]) for c in contacts])[keep]
    e_med, e_spread = _robust(e) if len(e) else (None, None)
    return SurfaceFit(
        z0_m=coef[0],
        slope=(coef[1], coef[2]),
        slope_se=se,
        residual_m=spread,
        contacts=len(z),
        rejected=int(np.count_nonzero(~keep)),
        restitution=e_med,
        restitution_spread=e_spread,
    )


def net_crossing(flight: Recorded) -> float | None:
    """Height [m] of the flight's centre where it first crosses the net's plane y = 0."""
    y = flight.p[:, 1]
    i = np.flatnonzero((y[:-1] > 0.0) & (y[1:] <= 0.0))
    if not i.size:
        return None
    k = int(i[0])
    share = y[k] / (y[k] - y[k + 1])
    return float(flight.p[k, 2] + share * (flight.p[k + 1, 2] - flight.p[k, 2]))


def calibrate_table(flights: Iterable[Recorded], table: TableParams, radius_m: float) -> SurfaceFit | None:
    """The surface fitted to the flights' contacts, and whether the set-up has a net: a ball
    whose centre crosses y = 0 less than a radius over the tape would have touched it. The
    flights are gone through once (a generator keeps a long recording out of memory)."""
    contacts: list[Contact] = []
    crossings: list[float] = []
    for f in flights:
        contacts += find_contacts(f.t, f.p)
        z = net_crossing(f)
        if z is not None:
            crossings.append(z)
    fit = fit_surface(contacts, radius_m)
    if fit is None:
        return None
    tape = fit.z0_m + table.net_height_m + radius_m
    return replace(fit, below_net=sum(z < tape for z in crossings), net_crossings=len(crossings))


def has_net(fit: SurfaceFit) -> bool:
    return not (fit.below_net >= 3 and fit.below_net > NO_NET_SHARE * fit.net_crossings)


def apply(fit: SurfaceFit, table: TableParams) -> TableParams:
    """The table with the fitted surface, restitution and net."""
    e = table.restitution if fit.restitution is None else min(fit.restitution, 1.0)
    return replace(table, surface_z_m=fit.z0_m, surface_slope=fit.slope, restitution=e, has_net=has_net(fit))


def overlay(fit: SurfaceFit) -> str:
    """The config overlay (TOML) that puts the model's table where the fit found it."""
    lines = [
        "[physics.table]",
        f"surface_z_m = {fit.z0_m:.4f}",
        f"surface_slope = [{fit.slope[0]:.5f}, {fit.slope[1]:.5f}]",
    ]
    if fit.restitution is not None:
        lines.append(f"restitution = {min(fit.restitution, 1.0):.3f}")
    lines.append(f"has_net = {'true' if has_net(fit) else 'false'}")
    return "\n".join(lines)
