"""Ball tracking: an extended Kalman filter on the flight model, with spin in the state.

State x = [p (3) m, v (3) m/s, w (3) rad/s], world frame; measurement z = p (triangulated).
    predict:  x = flight(x, dt) by RK4 with table bounces (physics model, trajectory.fly)
              F = I + A dt + A^2 dt^2 / 2,  A = d f / d x of  f = [v, a(v, w), -k_w w]  (flight.py)
              P = F P F' + Q   (white acceleration noise on v, random walk on w)
    update:   y = z - H x,  S = H P H' + R,  gate y' S^-1 y <= chi2 gate,  K = P H' S^-1,
              P = (I - K H) P   (symmetrised)
Spin is not seen directly: it is estimated from how the flight curves (the lift) and how the
bounce turns it, so the prediction learns what varies ball to ball instead of using
constants. Across a bounce the transition is linearised by finite differences.
A track starts from the first observations (velocity from a line fit), ends when the ball
is lost (too many gated observations or too long unseen).

The filter is written out here rather than taken from filterpy: H only selects the position,
so the update is a handful of 9x3 products, and filterpy's general EKF (deep copies, general
H, stored intermediates) took half of the 0.1 ms an observation may cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ttbot.physics.flight import Coefficients, rk4_step
from ttbot.physics.model import BallState, PhysicsParams
from ttbot.physics.table import contact_gap
from ttbot.physics.trajectory import Stop, fly
from ttbot.schema import param

FD_STEP = np.array([1e-4] * 3 + [1e-3] * 3 + [1e-1] * 3)  # finite-difference steps across a bounce
MAX_SPEED_MPS = 40.0  # faster than any ball is hit (the record smash: 31 m/s): the estimate has diverged
MAX_SPIN_RADPS = 3000.0  # likewise for the spin (launchers reach 2,300 rad/s)
ROOM_M = 20.0  # and for a position this far from the table's centre
EYE3, EYE9 = np.eye(3), np.eye(9)
# where transition() puts its entries of A: dp/dv, A_v, A_w, the spin decay
_A_ROWS = np.array([0, 1, 2] + [3 + i for i in range(3) for _ in range(3)] * 2 + [6, 7, 8])
_A_COLS = np.array(
    [3, 4, 5] + [3 + j for _ in range(3) for j in range(3)] + [6 + j for _ in range(3) for j in range(3)] + [6, 7, 8]
)
# where predict() adds Q: (p, p), (p, v), (v, p), (v, v) per axis, (w, w)
_Q_ROWS = np.array([0, 1, 2, 0, 1, 2, 3, 4, 5, 3, 4, 5, 6, 7, 8])
_Q_COLS = np.array([0, 1, 2, 3, 4, 5, 0, 1, 2, 3, 4, 5, 6, 7, 8])


@dataclass(frozen=True)
class TrackerConfig:
    """The tracker's noise model, gating and track management."""

    sigma_meas_m: float = param(0.003, gt=0.0, le=0.1)  # triangulation noise per axis [m]
    sigma_accel_mps2: float = param(0.3, ge=0.0, le=100.0)  # unmodelled acceleration (white) [m/s^2]
    sigma_spin_radps_per_sqrt_s: float = param(50.0, ge=0.0, le=1000.0)  # spin random walk
    sigma_spin0_radps: float = param(100.0, gt=0.0, le=1000.0)  # prior spread of the spin at track start
    sigma_v0_mps: float = param(2.0, gt=0.0, le=20.0)  # velocity spread after the start fit
    init_points: int = param(4, ge=2, le=20)  # observations that start a track
    gate_chi2: float = param(16.27, gt=0.0)  # Mahalanobis gate on the 3-D innovation
    max_misses: int = param(5, ge=1)  # consecutive gated observations that end a track
    max_gap_s: float = param(0.1, gt=0.0)  # a track unseen this long ends
    bounce_sigma_v_mps: float = param(0.6, ge=0.0, le=5.0)  # velocity uncertainty a bounce adds


class BallTracker:
    """One ball's EKF. `update(t, z)` takes an observation; `state` is the estimate."""

    def __init__(self, physics: PhysicsParams, cfg: TrackerConfig) -> None:
        self.physics = physics
        self.cfg = cfg
        self.coefficients = Coefficients.of(physics.ball)
        self.table_gap = contact_gap(physics.table, physics.ball)
        self.R = EYE3 * cfg.sigma_meas_m**2
        self.starts = 0  # tracks started so far (a new value means a new ball)
        self.diverged = 0  # tracks ended because the estimate left what a ball can do
        self.reset()

    def reset(self) -> None:
        self.x: np.ndarray | None = None  # the state estimate (None: no track)
        self.P = np.zeros((9, 9))  # its covariance
        self.t = 0.0
        self.pending: list[tuple[float, np.ndarray]] = []
        self.misses = 0
        self.gated = 0
        self.bounces = 0
        self.last_bounce: BallState | None = None  # the estimate at its last table contact
        self.rejected: list[tuple[float, np.ndarray]] = []  # the gated observations since the last accepted one

    @property
    def active(self) -> bool:
        return self.x is not None

    @property
    def state(self) -> BallState:
        x = self.x
        return BallState(self.t, x[0:3].copy(), x[3:6].copy(), x[6:9].copy())

    @property
    def covariance(self) -> np.ndarray:
        return self.P.copy()

    def _start(self) -> None:
        ts = np.array([t for t, _ in self.pending])
        zs = np.array([z for _, z in self.pending])
        g = np.array([0.0, 0.0, -self.physics.ball.gravity_mps2])
        tc = ts - ts[-1]
        # p(t) = p + v t + g t^2 / 2 through the first points (least squares in p and v)
        design = np.column_stack([np.ones_like(tc), tc])
        coef, *_ = np.linalg.lstsq(design, zs - 0.5 * np.outer(tc**2, g), rcond=None)
        c = self.cfg
        self.x = np.concatenate([coef[0], coef[1], np.zeros(3)])
        self.P = np.diag([c.sigma_meas_m**2] * 3 + [c.sigma_v0_mps**2] * 3 + [c.sigma_spin0_radps**2] * 3)
        self.t, self.pending = float(ts[-1]), []
        self.starts += 1

    def _propagate(self, x: np.ndarray, t0: float, dt: float) -> tuple[np.ndarray, tuple[BallState, ...]]:
        if dt <= self.physics.integration.dt_s:  # one RK4 step: no table contact in it, the usual case
            s = tuple(x.tolist())
            s1 = rk4_step(s, dt, self.coefficients)
            if self.table_gap.of(s1) >= 0.0 or self.table_gap.of(s) < 0.0 <= self.table_gap.rate(s):
                return np.array(s1), ()
        flight = fly(
            BallState(t0, x[0:3], x[3:6], x[6:9]), self.physics, Stop(bounces_allowed=1, until_t=t0 + dt, net=False)
        )
        s = flight.state
        return np.concatenate([s.p, s.v, s.w]), flight.bounces

    def transition(self, x: np.ndarray, dt: float) -> np.ndarray:
        """F (9, 9): the linearised flight over dt [s] from state x, second order in dt."""
        # A = [[0, I, 0], [0, A_v, A_w], [0, 0, -k_w I]] of the flight model (flight.py):
        # a = g - k_d |v| v + m c, c = w x v, m = k_m / (1 + G), G = r_s |c| / |v|^2 (S / S_half);
        # A_v = -k_d (|v| I + v v' / |v|) + m [w]x + c dm/dv',  A_w = -m [v]x + c dm/dw'
        # (on floats, then placed at once: numpy's cost per call on 3x3 blocks was most of an update)
        b = self.physics.ball
        vx, vy, vz, wx, wy, wz = x[3:9].tolist()
        speed2 = max(vx * vx + vy * vy + vz * vz, 1e-12)
        speed = math.sqrt(speed2)
        cx, cy, cz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx
        q = math.sqrt(cx * cx + cy * cy + cz * cz)
        r_s = self.coefficients.r_s
        sat = r_s * q / speed2
        m = b.k_m / (1.0 + sat)
        d = -b.k_d / speed
        ds = -b.k_d * speed
        a_v = [
            d * vx * vx + ds, d * vx * vy - m * wz, d * vx * vz + m * wy,
            d * vy * vx + m * wz, d * vy * vy + ds, d * vy * vz - m * wx,
            d * vz * vx - m * wy, d * vz * vy + m * wx, d * vz * vz + ds,
        ]  # fmt: skip
        a_w = [0.0, m * vz, -m * vy, -m * vz, 0.0, m * vx, m * vy, -m * vx, 0.0]
        if q > 1e-9:  # the saturation's own derivative: dm = -m / (1 + G) dG, dG = r_s (dq / |v|^2 - 2 q v' dv / |v|^4)
            k = -m / (1.0 + sat) * r_s / speed2
            kq, k2 = k / q, 2.0 * k * q / speed2
            # dq/dv = c' [w]x / q, dq/dw = -c' [v]x / q
            dm_v = (
                kq * (cy * wz - cz * wy) - k2 * vx,
                kq * (cz * wx - cx * wz) - k2 * vy,
                kq * (cx * wy - cy * wx) - k2 * vz,
            )
            dm_w = (-kq * (cy * vz - cz * vy), -kq * (cz * vx - cx * vz), -kq * (cx * vy - cy * vx))
            for i, ci in enumerate((cx, cy, cz)):
                for j in range(3):
                    a_v[3 * i + j] += ci * dm_v[j]
                    a_w[3 * i + j] += ci * dm_w[j]
        A = np.zeros((9, 9))
        A[_A_ROWS, _A_COLS] = [1.0, 1.0, 1.0, *a_v, *a_w, *([-b.spin_decay_per_s] * 3)]
        return EYE9 + A * dt + (A @ A) * (0.5 * dt * dt)

    def predict(self, t: float) -> None:
        """Move the estimate to time t [s]."""
        dt = t - self.t
        if dt <= 0.0:
            return
        c = self.cfg
        x_new, bounced = self._propagate(self.x, self.t, dt)
        if bounced:
            F = np.empty((9, 9))  # the bounce is not smooth: linearise the whole step numerically
            for k in range(9):
                dx = np.zeros(9)
                dx[k] = FD_STEP[k]
                F[:, k] = (self._propagate(self.x + dx, self.t, dt)[0] - x_new) / FD_STEP[k]
            self.bounces += 1
            self.last_bounce = bounced[-1]
        else:
            F = self.transition(self.x, dt)
        qa = c.sigma_accel_mps2**2
        # white acceleration: Q for (p, v) per axis; random walk on w
        P = F @ self.P @ F.T  # P = F P F' + Q
        pp, pv, vv = qa * dt**3 / 3.0, qa * dt**2 / 2.0, qa * dt + (c.bounce_sigma_v_mps**2 if bounced else 0.0)
        ww = c.sigma_spin_radps_per_sqrt_s**2 * dt
        P[_Q_ROWS, _Q_COLS] += [pp, pp, pp, pv, pv, pv, pv, pv, pv, vv, vv, vv, ww, ww, ww]
        self.x, self.P, self.t = x_new, P, t

    def update(self, t: float, z: np.ndarray) -> bool:
        """Take an observation z [m] at time t [s]; False if it was gated out (or buffered)."""
        z = np.asarray(z, float)
        if self.x is None:
            if self.pending and t - self.pending[-1][0] > self.cfg.max_gap_s:
                self.pending = []  # what came before the gap is another ball, or none
            self.pending.append((t, z))
            if len(self.pending) >= self.cfg.init_points:
                self._start()
            return True
        if t - self.t > self.cfg.max_gap_s:
            self.reset()
            self.pending.append((t, z))
            return True
        self.predict(t)
        y = z - self.x[0:3]
        S_inv = _inverse_sym3(self.P[0:3, 0:3] + self.R)
        if float(y @ S_inv @ y) > self.cfg.gate_chi2:  # Mahalanobis gate
            self.misses += 1
            self.gated += 1
            self.rejected.append((t, z))
            if self.misses >= self.cfg.max_misses:
                # the track is over; what it rejected is most likely the next ball (a hit reversed it)
                rejected = self.rejected
                self.reset()
                for tr, zr in rejected:
                    self.update(tr, zr)
            return False
        self.misses = 0
        self.rejected = []
        HP = self.P[0:3, :]
        K = HP.T @ S_inv  # K = P H' S^-1
        self.x = self.x + K @ y
        # P = (I - K H) P, kept symmetric (rounding left alone makes P lopsided, and the gain
        # then pulls away from the data)
        P = self.P - K @ HP
        self.P = 0.5 * (P + P.T)
        if not self._plausible():
            self.diverged += 1
            self.reset()
        return True

    def _plausible(self) -> bool:
        """The estimate is one a ball can have (a filter fed what the model cannot follow, such
        as a ball stopped by a racket, may run away)."""
        px, py, pz, vx, vy, vz, wx, wy, wz = self.x.tolist()
        # comparisons are False for NaN: a non-finite estimate is not plausible either
        return (
            abs(px) <= ROOM_M
            and abs(py) <= ROOM_M
            and abs(pz) <= ROOM_M
            and vx * vx + vy * vy + vz * vz <= MAX_SPEED_MPS**2
            and wx * wx + wy * wy + wz * wz <= MAX_SPIN_RADPS**2
        )


def _inverse_sym3(S: np.ndarray) -> np.ndarray:
    """The inverse of a symmetric positive 3x3 matrix by its cofactors (numpy's general inverse
    costs more than the rest of an update's arithmetic)."""
    (a, b, c), (_, d, e), (_, _, f) = S.tolist()
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    k = 1.0 / (a * A + b * B + c * C)
    return np.array([[A * k, B * k, C * k], [B * k, D * k, E * k], [C * k, E * k, F * k]])
