"""Table and net geometry (ITTF sizes from config) and the table bounce."""

from __future__ import annotations

import numpy as np

from app.physics.contact import impact
from app.physics.model import BallParams, TableParams

UP = np.array([0.0, 0.0, 1.0])
STILL = np.zeros(3)


def on_table(x, y, table: TableParams):
    """True where the point (x, y) [m] lies on the playing surface (lines included)."""
    return (np.abs(x) <= 0.5 * table.width_m) & (np.abs(y) <= 0.5 * table.length_m)


def hits_net(x, z, table: TableParams, ball: BallParams):
    """True where a ball whose centre crosses the net plane y = 0 at (x, z) touches the net.

    The net is a vertical sheet from the surface to net_height_m, net_overhang_m beyond each
    side line; the ball touches it when its centre passes within one radius of the tape.
    """
    half_span = 0.5 * table.width_m + table.net_overhang_m
    return (np.abs(x) <= half_span + ball.radius_m) & (z < table.net_height_m + ball.radius_m)


def bounce(v: np.ndarray, w: np.ndarray, table: TableParams, ball: BallParams):
    """Ball leaving the table after a bounce (Nakashima et al. 2010 rigid model, contact.py)."""
    return impact(v, w, UP, STILL, table.restitution, table.friction, ball.radius_m)
