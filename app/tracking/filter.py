"""Ball tracking: an extended Kalman filter on the flight model, with spin in the state.

State x = [p (3) m, v (3) m/s, w (3) rad/s], world frame; measurement z = p (triangulated).
    predict:  x = flight(x, dt) by RK4 with table bounces (physics model, trajectory.fly)
              F = I + A dt,  A = d f / d x of  f = [v, g - k_d |v| v + k_m w x v, -k_w w]
              P = F P F' + Q   (white acceleration noise on v, random walk on w)
    update:   y = z - H x,  S = H P H' + R,  gate y' S^-1 y <= chi2 gate,  K = P H' S^-1
Spin is not seen directly: it is estimated from how the flight curves (Magnus) and how the
bounce turns it, so the prediction learns what varies ball to ball instead of using
constants. Across a bounce the transition is linearised by finite differences.
A track starts from the first observations (velocity from a line fit), ends when the ball
is lost (too many gated observations or too long unseen).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from app.physics.model import BallState, PhysicsParams
from app.physics.trajectory import Stop, fly
from app.schema import param

H = np.hstack([np.eye(3), np.zeros((3, 6))])
FD_STEP = np.array([1e-4] * 3 + [1e-3] * 3 + [1e-1] * 3)  # finite-difference steps across a bounce


@dataclass(frozen=True)
class TrackerConfig:
    """The tracker's noise model, gating and track management."""

    sigma_meas_m: float = param(gt=0.0, le=0.1)  # triangulation noise per axis [m]
    sigma_accel_mps2: float = param(ge=0.0, le=100.0)  # unmodelled acceleration (white) [m/s^2]
    sigma_spin_radps_per_sqrt_s: float = param(ge=0.0, le=1000.0)  # spin random walk
    sigma_spin0_radps: float = param(gt=0.0, le=1000.0)  # prior spread of the spin at track start
    sigma_v0_mps: float = param(gt=0.0, le=20.0)  # velocity spread after the start fit
    init_points: int = param(ge=2, le=20)  # observations that start a track
    gate_chi2: float = param(gt=0.0)  # Mahalanobis gate on the 3-D innovation
    max_misses: int = param(ge=1)  # consecutive gated observations that end a track
    max_gap_s: float = param(gt=0.0)  # a track unseen this long ends
    bounce_sigma_v_mps: float = param(ge=0.0, le=5.0)  # velocity uncertainty a bounce adds


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


class BallTracker:
    """One ball's EKF. `update(t, z)` takes an observation; `state` is the estimate."""

    def __init__(self, physics: PhysicsParams, cfg: TrackerConfig) -> None:
        self.physics = physics
        self.cfg = cfg
        self.starts = 0  # tracks started so far (a new value means a new ball)
        self.reset()

    def reset(self) -> None:
        self.ekf: ExtendedKalmanFilter | None = None
        self.t = 0.0
        self.pending: list[tuple[float, np.ndarray]] = []
        self.misses = 0
        self.gated = 0
        self.bounces = 0
        self.last_bounce: BallState | None = None  # the estimate at its last table contact
        self.rejected: list[tuple[float, np.ndarray]] = []  # the gated observations since the last accepted one

    @property
    def active(self) -> bool:
        return self.ekf is not None

    @property
    def state(self) -> BallState:
        x = self.ekf.x
        return BallState(self.t, x[0:3].copy(), x[3:6].copy(), x[6:9].copy())

    @property
    def covariance(self) -> np.ndarray:
        return self.ekf.P.copy()

    def _start(self) -> None:
        ts = np.array([t for t, _ in self.pending])
        zs = np.array([z for _, z in self.pending])
        g = np.array([0.0, 0.0, -self.physics.ball.gravity_mps2])
        tc = ts - ts[-1]
        # p(t) = p + v t + g t^2 / 2 through the first points (least squares in p and v)
        design = np.column_stack([np.ones_like(tc), tc])
        coef, *_ = np.linalg.lstsq(design, zs - 0.5 * np.outer(tc**2, g), rcond=None)
        ekf = ExtendedKalmanFilter(dim_x=9, dim_z=3)
        ekf.x = np.concatenate([coef[0], coef[1], np.zeros(3)])
        c = self.cfg
        ekf.P = np.diag([c.sigma_meas_m**2] * 3 + [c.sigma_v0_mps**2] * 3 + [c.sigma_spin0_radps**2] * 3)
        ekf.R = np.eye(3) * c.sigma_meas_m**2
        self.ekf, self.t, self.pending = ekf, ts[-1], []
        self.starts += 1

    def _propagate(self, x: np.ndarray, t0: float, dt: float) -> tuple[np.ndarray, tuple[BallState, ...]]:
        flight = fly(BallState(t0, x[0:3], x[3:6], x[6:9]), self.physics, Stop(bounces_allowed=1, until_t=t0 + dt))
        s = flight.state
        return np.concatenate([s.p, s.v, s.w]), flight.bounces

    def transition(self, x: np.ndarray, dt: float) -> np.ndarray:
        """F (9, 9): the linearised flight over dt [s] from state x, second order in dt."""
        # A = d[v, a(v, w), -k_w w] / d[p, v, w] (paper-notes flight model)
        b = self.physics.ball
        v, w = x[3:6], x[6:9]
        speed = max(float(np.linalg.norm(v)), 1e-9)
        a_v = -b.k_d * (speed * np.eye(3) + np.outer(v, v) / speed) + b.k_m * _skew(w)
        a_w = -b.k_m * _skew(v)
        A = np.zeros((9, 9))
        A[0:3, 3:6] = np.eye(3)
        A[3:6, 3:6] = a_v
        A[3:6, 6:9] = a_w
        A[6:9, 6:9] = -b.spin_decay_per_s * np.eye(3)
        return np.eye(9) + A * dt + 0.5 * (A @ A) * dt * dt

    def predict(self, t: float) -> None:
        """Move the estimate to time t [s]."""
        dt = t - self.t
        if dt <= 0.0:
            return
        ekf, c = self.ekf, self.cfg
        x_new, bounced = self._propagate(ekf.x, self.t, dt)
        if bounced:
            F = np.empty((9, 9))  # the bounce is not smooth: linearise the whole step numerically
            for k in range(9):
                dx = np.zeros(9)
                dx[k] = FD_STEP[k]
                F[:, k] = (self._propagate(ekf.x + dx, self.t, dt)[0] - x_new) / FD_STEP[k]
            self.bounces += 1
            self.last_bounce = bounced[-1]
        else:
            F = self.transition(ekf.x, dt)
        q = np.zeros((9, 9))
        qa = c.sigma_accel_mps2**2
        # white acceleration: Q for (p, v) per axis; random walk on w
        q[0:3, 0:3] = np.eye(3) * qa * dt**3 / 3.0
        q[0:3, 3:6] = q[3:6, 0:3] = np.eye(3) * qa * dt**2 / 2.0
        q[3:6, 3:6] = np.eye(3) * qa * dt
        q[6:9, 6:9] = np.eye(3) * c.sigma_spin_radps_per_sqrt_s**2 * dt
        if bounced:
            q[3:6, 3:6] += np.eye(3) * c.bounce_sigma_v_mps**2
        ekf.x = x_new
        ekf.P = F @ ekf.P @ F.T + q  # P = F P F' + Q
        self.t = t

    def update(self, t: float, z: np.ndarray) -> bool:
        """Take an observation z [m] at time t [s]; False if it was gated out (or buffered)."""
        z = np.asarray(z, float)
        if self.ekf is None:
            self.pending.append((t, z))
            if len(self.pending) >= self.cfg.init_points:
                self._start()
            return True
        if t - self.t > self.cfg.max_gap_s:
            self.reset()
            self.pending.append((t, z))
            return True
        self.predict(t)
        ekf = self.ekf
        y = z - ekf.x[0:3]
        S = ekf.P[0:3, 0:3] + ekf.R
        if float(y @ np.linalg.solve(S, y)) > self.cfg.gate_chi2:  # Mahalanobis gate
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
        ekf.update(z, HJacobian=lambda _x: H, Hx=lambda x: x[0:3])
        return True
