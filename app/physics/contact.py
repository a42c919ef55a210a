"""Impact of the ball on a moving plane (table or racket rubber) with restitution and friction.

Rigid-ball rebound model of Nakashima et al. 2010, "Modeling of rebound phenomenon of a rigid
ball with friction and elastic effects" (ACC), written for any plane normal n moving at v_plane.
In the frame of the plane, u = v - v_plane; the contact point slips with
    v_T = u_t - r (w x n)                               (u_t: tangential part of u)
and the friction impulse is alpha * m * |v_T| against it, with
    alpha = min(mu (1 + e) |u_n| / |v_T|, 2/5)          (2/5: rolling, thin shell I = 2/3 m r^2)
    u'    = u_t - alpha v_T - e u_n n
    w'    = w + 3 alpha / (2 r) (n x v_T)
Arrays broadcast over leading axes: v, w, n, v_plane of shape (3,) or (N, 3).
"""

from __future__ import annotations

import math

import numpy as np

ROLLING_ALPHA = 0.4  # slip stops when 5/2 alpha = 1 for a thin spherical shell


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1, keepdims=True)


_NEXT, _PREV = [1, 2, 0], [2, 0, 1]


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis: numpy's cross costs ten times more on small arrays."""
    return a[..., _NEXT] * b[..., _PREV] - a[..., _PREV] * b[..., _NEXT]


def impact(
    v: np.ndarray,
    w: np.ndarray,
    n: np.ndarray,
    v_plane: np.ndarray,
    restitution: float | np.ndarray,
    friction: float,
    radius_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Outgoing (v, w) of a ball hitting a plane with unit normal n (pointing to the ball side).

    `restitution` is e at this impact (callers look it up from the normal speed). A ball that
    does not approach the plane (u . n >= 0) comes back unchanged: there is no impact.
    """
    if np.ndim(v) == 1 and np.ndim(n) == 1 and np.ndim(v_plane) == 1:
        return _impact_one(v, w, n, v_plane, float(restitution), friction, radius_m)
    u = v - v_plane
    u_n = _dot(u, n)
    u_t = u - u_n * n
    v_t = u_t - radius_m * cross(w, n)
    slip = np.linalg.norm(v_t, axis=-1, keepdims=True)
    e = np.reshape(restitution, np.shape(u_n)) if np.ndim(restitution) else restitution
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = np.where(slip > 0.0, friction * (1.0 + e) * np.abs(u_n) / slip, 0.0)
    alpha = np.minimum(alpha, ROLLING_ALPHA)
    u_out = u_t - alpha * v_t - e * u_n * n
    w_out = w + 1.5 * alpha / radius_m * cross(n, v_t)
    approaching = u_n < 0.0
    return np.where(approaching, u_out + v_plane, v), np.where(approaching, w_out, w)


def _impact_one(v, w, n, v_plane, e: float, friction: float, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """impact() for one ball: the same equations in plain floats instead of array masks (the
    planner's root finding calls it thousands of times a second: several times faster this way)."""
    v_f, w_f, n_f, plane_f = (tuple(map(float, a)) for a in (v, w, n, v_plane))
    floats = impact_floats(v_f, w_f, n_f, plane_f, e, friction, radius_m)  # type: ignore[arg-type]
    if floats is None:
        return v, w
    return np.array(floats[0]), np.array(floats[1])


Vec3 = tuple[float, float, float]


def impact_floats(
    v: Vec3, w: Vec3, n: Vec3, v_plane: Vec3, e: float, friction: float, radius_m: float
) -> tuple[Vec3, Vec3] | None:
    """impact() on tuples of floats; None where the ball does not approach the plane (no impact)."""
    nx, ny, nz = n
    ux, uy, uz = v[0] - v_plane[0], v[1] - v_plane[1], v[2] - v_plane[2]
    u_n = ux * nx + uy * ny + uz * nz
    if u_n >= 0.0:
        return None
    wx, wy, wz = w
    # v_T = u_t - r (w x n)
    tx = ux - u_n * nx - radius_m * (wy * nz - wz * ny)
    ty = uy - u_n * ny - radius_m * (wz * nx - wx * nz)
    tz = uz - u_n * nz - radius_m * (wx * ny - wy * nx)
    slip = math.sqrt(tx * tx + ty * ty + tz * tz)
    alpha = min(friction * (1.0 + e) * -u_n / slip, ROLLING_ALPHA) if slip > 0.0 else 0.0
    k = 1.5 * alpha / radius_m  # w' = w + k (n x v_T)
    v_out = (
        ux - u_n * nx - alpha * tx - e * u_n * nx + v_plane[0],
        uy - u_n * ny - alpha * ty - e * u_n * ny + v_plane[1],
        uz - u_n * nz - alpha * tz - e * u_n * nz + v_plane[2],
    )
    return v_out, (wx + k * (ny * tz - nz * ty), wy + k * (nz * tx - nx * tz), wz + k * (nx * ty - ny * tx))
