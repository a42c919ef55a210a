"""Table and net geometry (ITTF sizes and the set-up's surface plane from config) and the bounce.

The surface is the plane z = surface_z_m + slope_x x + slope_y y of the world frame (flat at
z = 0 unless a set-up's calibration says otherwise). A ball touches it when its centre is one
radius from that plane, along the plane's unit normal n (pointing up).
"""

from __future__ import annotations

import math

import numpy as np

from ttbot.physics.contact import impact
from ttbot.physics.flight import Gap
from ttbot.physics.model import BallParams, TableParams

STILL = np.zeros(3)


def on_table(x, y, table: TableParams):
    """True where the point (x, y) [m] lies on the playing surface (lines included)."""
    return (np.abs(x) <= 0.5 * table.width_m) & (np.abs(y) <= 0.5 * table.length_m)


def surface_z(x, y, table: TableParams):
    """Height [m] of the table's surface plane under (x, y) [m]."""
    sx, sy = table.surface_slope
    return table.surface_z_m + sx * x + sy * y


def normal(table: TableParams) -> np.ndarray:
    """The surface's unit normal, pointing up."""
    sx, sy = table.surface_slope
    return np.array([-sx, -sy, 1.0]) / math.sqrt(1.0 + sx * sx + sy * sy)


def contact_gap(table: TableParams, ball: BallParams) -> Gap:
    """The plane of the ball's centre when it touches the table: gap < 0 is inside the table."""
    n = normal(table)
    return Gap(float(n[0]), float(n[1]), float(n[2]), float(n[2]) * table.surface_z_m + ball.radius_m)


def contact_z(x, y, table: TableParams, ball: BallParams):
    """Height [m] of the ball's centre touching the table at (x, y) [m]."""
    sx, sy = table.surface_slope
    return surface_z(x, y, table) + ball.radius_m * math.sqrt(1.0 + sx * sx + sy * sy)


def hits_net(x, z, table: TableParams, ball: BallParams):
    """True where a ball whose centre crosses the net plane y = 0 at (x, z) touches the net.

    The net is a vertical sheet from the surface to net_height_m, net_overhang_m beyond each
    side line; the ball touches it when its centre passes within one radius of the tape. A
    set-up without a net (table.has_net false) never stops a ball there.
    """
    if not table.has_net:
        return np.zeros(np.shape(x), bool) if np.ndim(x) else False
    half_span = 0.5 * table.width_m + table.net_overhang_m
    top = surface_z(x, 0.0, table) + table.net_height_m
    return (np.abs(x) <= half_span + ball.radius_m) & (z < top + ball.radius_m)


def bounce(v: np.ndarray, w: np.ndarray, table: TableParams, ball: BallParams):
    """Ball leaving the table after a bounce (Nakashima et al. 2010 rigid model, contact.py)."""
    return impact(v, w, normal(table), STILL, table.restitution, table.friction, ball.radius_m)
