"""Newton's method with Broyden's updates on three equations in three unknowns, in Python floats.

The planner's two root finders, the return's shot (ballistics.py: v_out reaching the landing
point at the flight time) and the racket (racket.py: R_h giving v_out), each solve a smooth
3 x 3 system six or seven times a plan. On (3,) arrays numpy's per-call cost is most of the
work: a 3 x 3 `np.linalg.solve` costs about 7 us, `np.outer` 4 us, `np.max(np.abs(r))` 3 us,
where the same arithmetic on floats costs well under a microsecond each. Here vectors are
tuples of three floats and matrices tuples of three rows.

    x_{k+1} = x_k - J_k^-1 r_k                                   (Newton)
    J_{k+1} = J_k + (dr - J_k dx) dx^T / (dx^T dx)               (Broyden 1965, the "good" update)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]  # rows


class SingularJacobian(ArithmeticError):
    """A pivot of the Jacobian is zero: no Newton step."""


def solve3(a: Mat3, b: Vec3) -> Vec3:
    """x with a x = b, by Cramer's rule on the cofactors (a Newton step: its error is corrected
    by the next one, so the pivoting of an LU buys nothing here)."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    c00, c01, c02 = a11 * a22 - a12 * a21, a12 * a20 - a10 * a22, a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0 or det != det:
        raise SingularJacobian
    b0, b1, b2 = b
    # x = adj(a) b / det, adj(a) the transposed cofactors
    x0 = b0 * c00 + b1 * (a02 * a21 - a01 * a22) + b2 * (a01 * a12 - a02 * a11)
    x1 = b0 * c01 + b1 * (a00 * a22 - a02 * a20) + b2 * (a02 * a10 - a00 * a12)
    x2 = b0 * c02 + b1 * (a01 * a20 - a00 * a21) + b2 * (a00 * a11 - a01 * a10)
    return (x0 / det, x1 / det, x2 / det)


def fd_jacobian(f: Callable[[Vec3], tuple[Vec3, Any]], x: Vec3, r: Vec3, step: float) -> Mat3:
    """Forward differences of the residual of f at x (r: its residual there), step in each unknown."""
    cols = []
    for k in range(3):
        xk = (x[0] + step, x[1], x[2]) if k == 0 else (x[0], x[1] + step, x[2]) if k == 1 else (x[0], x[1], x[2] + step)
        rk = f(xk)[0]
        cols.append(((rk[0] - r[0]) / step, (rk[1] - r[1]) / step, (rk[2] - r[2]) / step))
    return tuple((cols[0][i], cols[1][i], cols[2][i]) for i in range(3))  # type: ignore[return-value]


def newton_broyden(
    f: Callable[[Vec3], tuple[Vec3, Any]],
    x: Vec3,
    jac: Mat3 | None,
    tol: float,
    iterations: int,
    fd_step: float,
) -> tuple[Vec3, Vec3, Any, Mat3] | None:
    """A root of f(x) = (residual, aux): every residual component within tol, after at most
    `iterations` steps from x with the Jacobian jac (forward differences of fd_step when None).
    Returns (x, residual, aux, Jacobian) there, or None (no convergence, or a singular Jacobian)."""
    r, aux = f(x)
    if jac is None:
        jac = fd_jacobian(f, x, r, fd_step)
    for k in range(iterations + 1):
        if max(abs(r[0]), abs(r[1]), abs(r[2])) < tol:
            return x, r, aux, jac
        if k == iterations:
            break
        try:
            s0, s1, s2 = solve3(jac, (-r[0], -r[1], -r[2]))
        except SingularJacobian:
            return None
        x = (x[0] + s0, x[1] + s1, x[2] + s2)
        r_new, aux = f(x)
        ss = s0 * s0 + s1 * s1 + s2 * s2
        rows = []
        for row, rn, ro in zip(jac, r_new, r, strict=True):
            u = rn - ro - (row[0] * s0 + row[1] * s1 + row[2] * s2)
            rows.append((row[0] + u * s0 / ss, row[1] + u * s1 / ss, row[2] + u * s2 / ss))
        jac = tuple(rows)  # type: ignore[assignment]
        r = r_new
    return None
