"""The flight model's constants fitted to recorded flights: drag, lift, the table bounce.

Every flight is followed from its first sample through its first table contact up to just
before its second (or its end) by the model itself (trajectory.sample_batch: RK4, the
saturating lift, the Nakashima bounce on the set-up's table plane). Unknowns: per flight its
starting position and velocity, and its spin where none was measured (spindoe's spins.csv
gives one per flight: then it is taken as measured); shared by all flights the constants
asked for (k_d, k_m, lift_saturation_s, friction, restitution). All are found together by
nonlinear least squares on the positions (Levenberg-Marquardt, a robust soft-L1 loss at 3 mm;
a flight's samples depend on its own unknowns and the shared ones only, which the solver
uses).

Flights that the model with the fitted constants cannot follow (their residual beyond
REJECT_RMS_FACTOR x the median, e.g. a measured spin whose sign disagrees with how the flight
curves) are left out and the fit repeated once; they are named in the result.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ttbot.physics.model import PhysicsParams
from ttbot.physics.trajectory import sample_batch
from ttbot.tracking.contacts import find_contacts
from ttbot.tracking.recorded import Recorded

# name -> (lower, upper) bound of a constant the fit may free
BOUNDS = {
    "k_d": (0.0, 1.0),
    "k_m": (0.0, 0.05),
    "lift_saturation_s": (0.01, 100.0),
    "friction": (0.0, 2.0),
    "restitution": (0.3, 1.0),
}
BALL_KEYS = ("k_d", "k_m", "lift_saturation_s")
MIN_SAMPLES = 15
SOFT_L1_M = 0.003  # residuals beyond this count linearly, not squared [m]
SPIN_PRIOR_RADPS = 1000.0  # a weak prior on an unmeasured spin (its component along v barely shows)
REJECT_RMS_FACTOR = 3.0
REJECT_RMS_FLOOR_M = 0.006
AIR_DENSITY_KGPM3 = 1.2


@dataclass(frozen=True)
class FlightFit:
    """The fitted constants, their standard errors, and what the fit rests on."""

    constants: dict[str, float]
    errors: dict[str, float]
    flights: int  # flights in the final fit
    rejected: tuple[str, ...]  # left out: the model with the fitted constants does not follow them
    too_short: tuple[str, ...]  # fewer than MIN_SAMPLES samples before the second contact
    rms_median_m: float  # median over the flights of the residual's rms
    measured_spins: bool

    def physics(self, base: PhysicsParams) -> PhysicsParams:
        """`base` with the fitted constants."""
        return _with(base, self.constants)

    def lift_coefficient_max(self, base: PhysicsParams) -> float:
        """C_L,max = k_m S_half / (k_a r), k_a = 0.5 rho A / m: the lift coefficient at high spin."""
        b = self.physics(base).ball
        k_a = 0.5 * AIR_DENSITY_KGPM3 * np.pi * b.radius_m**2 / b.mass_kg
        return b.k_m * b.lift_saturation_s / (k_a * b.radius_m)

    def overlay(self) -> str:
        ball = [f"{k} = {self.constants[k]:.5g}" for k in BALL_KEYS if k in self.constants]
        table = [f"{k} = {self.constants[k]:.4g}" for k in ("friction", "restitution") if k in self.constants]
        parts = (["[physics.ball]", *ball] if ball else []) + (["[physics.table]", *table] if table else [])
        return "\n".join(parts)


@dataclass(frozen=True)
class _Segment:
    name: str
    t: np.ndarray
    p: np.ndarray
    spin: np.ndarray | None


def segment(flight: Recorded) -> _Segment:
    """The flight from its start to just before its second table contact."""
    contacts = find_contacts(flight.t, flight.p)
    end = contacts[1].index - 1 if len(contacts) > 1 else len(flight.t)
    return _Segment(flight.name, flight.t[:end], flight.p[:end], flight.spin)


def _start(seg: _Segment, gravity: float) -> np.ndarray:
    """Position and velocity at the first sample: a parabola under gravity through the first samples."""
    k = min(6, len(seg.t))
    tc = seg.t[:k] - seg.t[0]
    g = np.array([0.0, 0.0, -gravity])
    design = np.column_stack([np.ones(k), tc])
    coef, *_ = np.linalg.lstsq(design, seg.p[:k] - 0.5 * np.outer(tc**2, g), rcond=None)
    return np.concatenate([coef[0], coef[1]])


class _Problem:
    """The least-squares problem over the segments: per flight theta (6, or 9 with its spin),
    shared phi (the constants `free`)."""

    def __init__(self, segs: list[_Segment], physics: PhysicsParams, free: tuple[str, ...], measured: bool) -> None:
        self.segs, self.physics, self.free, self.measured = segs, physics, free, measured
        n = len(segs)
        self.k = 6 if measured else 9
        m = max(len(s.t) for s in segs)
        self.times = np.empty((n, m))
        self.z = np.zeros((n, m, 3))
        self.mask = np.zeros((n, m), bool)
        for i, s in enumerate(segs):
            k = len(s.t)
            self.times[i, :k], self.times[i, k:] = s.t - s.t[0], s.t[-1] - s.t[0]
            self.z[i, :k], self.mask[i, :k] = s.p, True
        self.weight = np.repeat(self.mask, 3, axis=1).astype(float)  # (n, 3m): padded samples count nothing
        self.spins = np.array([s.spin for s in segs]) if measured else None

    def start(self) -> tuple[np.ndarray, np.ndarray]:
        g = self.physics.ball.gravity_mps2
        theta = np.array([np.concatenate([_start(s, g), [] if self.measured else np.zeros(3)]) for s in self.segs])
        phi = np.array([_get(self.physics, name) for name in self.free])
        return theta, phi

    def physics_of(self, phi: np.ndarray) -> PhysicsParams:
        return _with(self.physics, dict(zip(self.free, phi.tolist(), strict=True)))

    def residuals(self, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Model minus recorded positions (n, 3m), zero at the padded samples."""
        spins = self.spins if self.measured else theta[:, 6:9]
        s0 = np.concatenate([theta[:, 0:6], spins], axis=1)
        model = sample_batch(s0, self.times, self.physics_of(phi))
        return (model - self.z).reshape(len(self.segs), -1) * self.weight

    def prior(self, theta: np.ndarray) -> np.ndarray:
        """The weak prior's residuals on unmeasured spins (n, 3), in the positions' units."""
        return np.zeros((len(theta), 0)) if self.measured else theta[:, 6:9] / SPIN_PRIOR_RADPS * SOFT_L1_M

    def rms(self, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
        r = self.residuals(theta, phi)
        return np.sqrt((r**2).sum(axis=1) / self.weight.sum(axis=1))


def _get(physics: PhysicsParams, name: str) -> float:
    return float(getattr(physics.ball if name in BALL_KEYS else physics.table, name))


def _with(physics: PhysicsParams, values: dict[str, float]) -> PhysicsParams:
    ball = replace(physics.ball, **{k: v for k, v in values.items() if k in BALL_KEYS})
    table = replace(physics.table, **{k: v for k, v in values.items() if k not in BALL_KEYS})
    return replace(physics, ball=ball, table=table)


def _robust(r: np.ndarray) -> tuple[float, np.ndarray]:
    """Soft-L1 cost sum 2 f^2 (sqrt(1 + (r/f)^2) - 1) and the IRLS weights 1 / sqrt(1 + (r/f)^2)."""
    u = 1.0 + (r / SOFT_L1_M) ** 2
    return float(np.sum(2.0 * SOFT_L1_M**2 * (np.sqrt(u) - 1.0))), 1.0 / np.sqrt(u)


FD_THETA = np.array([1e-5] * 3 + [1e-5] * 3 + [1e-2] * 3)  # finite-difference steps [m, m/s, rad/s]
MAX_ITERATIONS = 60
CONVERGED = 1e-5  # a relative decrease of the cost below this ends the iterations


def _solve(problem: _Problem, theta: np.ndarray, phi: np.ndarray):
    """Levenberg-Marquardt on the robust cost, the normal equations solved by their Schur
    complement: flights are independent given the shared constants, so the system is a
    k x k block per flight bordered by the shared columns. (scipy's least_squares with the
    sparsity given took minutes on 60 flights: it solves the whole system as one.)
    Returns (theta, phi, per-flight rms, covariance of phi)."""
    lo = np.array([BOUNDS[f][0] for f in problem.free])
    hi = np.array([BOUNDS[f][1] for f in problem.free])
    n, k, g = len(theta), problem.k, len(phi)

    def cost(th, ph):
        c, _ = _robust(problem.residuals(th, ph))
        return c + float(np.sum(problem.prior(th) ** 2))

    lam, current = 1e-3, cost(theta, phi)
    cov = np.zeros((g, g))
    for _ in range(MAX_ITERATIONS):
        r = problem.residuals(theta, phi)
        _, w = _robust(r)
        sw = np.sqrt(w)
        jt = np.empty((n, r.shape[1], k))
        for j in range(k):
            step = np.zeros(k)
            step[j] = FD_THETA[j]
            jt[:, :, j] = (problem.residuals(theta + step, phi) - r) / FD_THETA[j]
        jp = np.empty((n, r.shape[1], g))
        for j in range(g):
            d = 1e-5 * max(abs(phi[j]), 1e-3)
            jp[:, :, j] = (problem.residuals(theta, phi + d * np.eye(g)[j]) - r) / d
        jt *= sw[..., None]
        jp *= sw[..., None]
        rw = r * sw
        A = np.einsum("nrk,nrl->nkl", jt, jt)
        B = np.einsum("nrk,nrg->nkg", jt, jp)
        C = np.einsum("nrg,nrh->gh", jp, jp)
        gt = np.einsum("nrk,nr->nk", jt, rw)
        gp = np.einsum("nrg,nr->g", jp, rw)
        if not problem.measured:
            prior = (SOFT_L1_M / SPIN_PRIOR_RADPS) ** 2
            A[:, 6:9, 6:9] += np.eye(3) * prior
            gt[:, 6:9] += theta[:, 6:9] * prior
        cov = np.linalg.pinv(C - np.einsum("nkg,nkh->gh", B, np.linalg.solve(A, B))) if g else cov
        improved = False
        for _trial in range(12):
            Al = A + lam * np.einsum("nkk->nk", A)[:, :, None] * np.eye(k)
            Cl = C + lam * np.diag(np.diag(C))
            AiB = np.linalg.solve(Al, B)
            Aig = np.linalg.solve(Al, gt[..., None])[..., 0]
            if g:
                S = Cl - np.einsum("nkg,nkh->gh", B, AiB)
                rhs = gp - np.einsum("nkg,nk->g", B, Aig)
                dphi = -np.linalg.lstsq(S, rhs, rcond=None)[0]
            else:
                dphi = np.zeros(0)
            new_phi = np.clip(phi + dphi, lo, hi)
            new_theta = theta - Aig - np.einsum("nkg,g->nk", AiB, new_phi - phi)
            new = cost(new_theta, new_phi)
            if new < current:
                improved = current - new > CONVERGED * current
                theta, phi, current, lam = new_theta, new_phi, new, max(lam / 3.0, 1e-9)
                break
            lam *= 4.0
        if not improved:
            break
    dof = max(int(problem.weight.sum()) - n * k - g, 1)
    return theta, phi, problem.rms(theta, phi), cov * 2.0 * current / dof


def fit_flights(
    flights: list[Recorded], physics: PhysicsParams, free: tuple[str, ...], use_measured_spins: bool = True
) -> FlightFit | None:
    """The constants `free` fitted to the flights (physics: the set-up's table and the other
    constants); None if fewer than 3 flights are long enough."""
    unknown = [f for f in free if f not in BOUNDS]
    if unknown:
        raise ValueError(f"cannot fit {unknown}: only {', '.join(BOUNDS)}")
    segs = [segment(f) for f in flights]
    measured = use_measured_spins and all(f.spin is not None for f in flights)
    too_short = tuple(s.name for s in segs if len(s.t) < MIN_SAMPLES)
    segs = [s for s in segs if len(s.t) >= MIN_SAMPLES]
    if len(segs) < 3:
        return None
    problem = _Problem(segs, physics, free, measured)
    theta, phi, rms, cov = _solve(problem, *problem.start())
    limit = max(REJECT_RMS_FACTOR * float(np.median(rms)), REJECT_RMS_FLOOR_M)
    keep = rms <= limit
    rejected = tuple(s.name for s, k in zip(segs, keep, strict=True) if not k)
    if rejected and keep.sum() >= 3:
        problem = _Problem([s for s, k in zip(segs, keep, strict=True) if k], physics, free, measured)
        theta, phi, rms, cov = _solve(problem, theta[keep], phi)
    return FlightFit(
        constants=dict(zip(free, phi.tolist(), strict=True)),
        errors=dict(zip(free, np.sqrt(np.maximum(np.diag(cov), 0.0)).tolist(), strict=True)),
        flights=len(problem.segs),
        rejected=rejected,
        too_short=too_short,
        rms_median_m=float(np.median(rms)),
        measured_spins=measured,
    )
