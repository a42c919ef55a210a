"""Physical parameters of ball, table and racket (config sections) and the ball state."""

from __future__ import annotations

import bisect
import itertools
from dataclasses import dataclass, field

import numpy as np

from ttbot.errors import SchemaError
from ttbot.schema import param


@dataclass(frozen=True)
class BallParams:
    """Ball and its flight (flight.py): drag, a lift that saturates with the spin parameter, spin decay.

    a = g - k_d |v| v + k_m (w x v) / (1 + S / lift_saturation_s),  S = r |w x v| / |v|^2
    dw/dt = -spin_decay * w
    """

    radius_m: float = param(0.02, ge=0.01, le=0.05)  # ITTF: 40 mm ball
    mass_kg: float = param(0.0027, gt=0.0, le=0.01)  # ITTF: 2.7 g
    gravity_mps2: float = param(9.81, ge=9.0, le=10.0)  # magnitude of g, pointing -z
    k_d: float = param(0.162, ge=0.0, le=1.0)  # drag [1/m]; 0.5 C_D rho A / m, about 0.13
    k_m: float = param(
        0.0065, ge=0.0, le=0.05
    )  # Magnus at low spin [1/rad]; a_M = k_m (w x v) while S << lift_saturation_s
    lift_saturation_s: float = param(
        0.237, gt=0.0, le=1e6
    )  # spin parameter S at which the lift is half the linear Magnus term
    spin_decay_per_s: float = param(0.05, ge=0.0, le=10.0)  # exponential spin decay rate [1/s]


@dataclass(frozen=True)
class TableParams:
    """ITTF table. The world origin is the centre of its surface by definition; a set-up's
    calibration (`ttbot calibrate table`) says where the surface really is in its frame:
    z = surface_z_m + slope_x x + slope_y y."""

    length_m: float = param(2.74, gt=0.0, le=5.0)  # along y, 2.74 m
    width_m: float = param(1.525, gt=0.0, le=3.0)  # along x, 1.525 m
    height_m: float = param(0.76, gt=0.0, le=2.0)  # surface above the floor, 0.76 m
    net_height_m: float = param(0.1525, gt=0.0, le=0.5)  # top of the net above the surface, 0.1525 m
    net_overhang_m: float = param(0.1525, ge=0.0, le=0.5)  # net beyond each side line, 0.1525 m
    restitution: float = param(0.9, gt=0.0, le=1.0)  # normal restitution of the table, 0.88-0.93
    friction: float = param(0.239, ge=0.0, le=2.0)  # Coulomb friction ball-table
    surface_z_m: float = param(0.0, ge=-0.2, le=0.2)  # height of the surface at x = y = 0 [m]
    surface_slope: tuple[float, float] = param((0.0, 0.0), ge=-0.1, le=0.1, length=2)  # dz/dx, dz/dy of the surface
    has_net: bool = True  # false: a set-up without a net (a launcher's lab)


@dataclass(frozen=True)
class RacketParams:
    """Racket rubber: normal restitution as a function of the normal impact speed, friction."""

    # (normal impact speed [m/s], restitution) points, linearly interpolated, held at the ends
    restitution_table: tuple[tuple[float, float], ...] = param(
        ((4.0, 0.84), (7.5, 0.78), (10.0, 0.67)), min_length=1, ge=0.0
    )
    friction: float = param(0.25, ge=0.0, le=2.0)  # Coulomb friction ball-rubber

    def __post_init__(self) -> None:
        speeds = [s for s, _ in self.restitution_table]
        if any(b <= a for a, b in itertools.pairwise(speeds)):
            raise SchemaError("restitution_table", "increasing impact speeds", speeds)
        if any(not 0.0 < e <= 1.0 for _, e in self.restitution_table):
            raise SchemaError("restitution_table", "restitution values in (0, 1]", self.restitution_table)

    def restitution(self, normal_speed_mps: np.ndarray | float) -> np.ndarray | float:
        """Restitution at the given normal impact speed(s) [m/s]."""
        speeds, values = zip(*self.restitution_table, strict=True)
        return np.interp(normal_speed_mps, speeds, values)

    def restitution_at(self, normal_speed_mps: float) -> float:
        """restitution() of one speed in floats: np.interp's formula without its per-call cost
        (the racket solver asks for it at every impact it tries)."""
        table = self.restitution_table
        if normal_speed_mps >= table[-1][0]:
            return table[-1][1]
        if normal_speed_mps < table[0][0]:
            return table[0][1]
        j = bisect.bisect_right(table, normal_speed_mps, key=lambda point: point[0]) - 1
        (s0, e0), (s1, e1) = table[j], table[j + 1]
        if s0 == normal_speed_mps:
            return e0
        return (e1 - e0) / (s1 - s0) * (normal_speed_mps - s0) + e0


@dataclass(frozen=True)
class IntegrationParams:
    """Fixed-step RK4 integration of the flight with exact event times."""

    dt_s: float = param(0.05, gt=0.0, le=0.05)  # RK4 step [s]
    max_flight_s: float = param(2.0, gt=0.0, le=10.0)  # give up a flight after this long [s]


@dataclass(frozen=True)
class PhysicsParams:
    """All of the physics model, one config section."""

    ball: BallParams = field(default_factory=BallParams)
    table: TableParams = field(default_factory=TableParams)
    racket: RacketParams = field(default_factory=RacketParams)
    integration: IntegrationParams = field(default_factory=IntegrationParams)


@dataclass(frozen=True)
class BallState:
    """Ball at time t [s]: position p [m], velocity v [m/s], spin w [rad/s], world frame."""

    t: float
    p: np.ndarray
    v: np.ndarray
    w: np.ndarray

    @staticmethod
    def of(t: float, p, v, w=(0.0, 0.0, 0.0)) -> BallState:
        return BallState(float(t), np.asarray(p, float), np.asarray(v, float), np.asarray(w, float))
