"""A matrix-free GMRES (Saad & Schultz 1986) that runs under ``jit`` and reports how it did.

The implicit step (:class:`sibm.integrator.ImplicitStepper`) solves (I + ½Δt M H) ΔX = r with the
operator known only through products (a Hessian–vector product and one fluid solve each). The
unknowns are the immersed points' coordinates, a few thousand numbers, so a basis of up to
``max_iterations`` vectors is cheap to keep: no restarts (the solve fails if it has not converged
by then), orthogonalized by classical Gram–Schmidt applied twice (CGS2,
as accurate as modified Gram–Schmidt and one matrix product per pass). The residual is tracked by
Givens rotations, so the loop stops at the first iteration whose residual meets the tolerance.

``jax.scipy.sparse.linalg.gmres`` reports no iteration count or convergence flag; the run needs
both (a solve that fails to converge stops the run like a divergence), hence this one.
"""

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp


class SolverInfo(NamedTuple):
    """How one solve went: Krylov iterations used and the final relative residual ‖b − Ax‖/‖b‖
    (0 when b = 0)."""

    iterations: jnp.ndarray  # int
    residual: jnp.ndarray  # float


def gmres(apply: Callable, b, tolerance: float, max_iterations: int):
    """x with ‖b − A x‖ ≤ ``tolerance`` ‖b‖ (from x₀ = 0, at most ``max_iterations`` products
    ``apply(v) = A v``; ``b`` and ``v`` of any one shape). Returns (x, :class:`SolverInfo`); the
    caller decides what a residual above the tolerance means."""
    shape, m = b.shape, int(max_iterations)
    b = b.reshape(-1)
    beta = jnp.linalg.norm(b)
    safe_beta = jnp.where(beta > 0, beta, 1.0)
    basis = jnp.zeros((m + 1, b.size), b.dtype).at[0].set(b / safe_beta)
    hessenberg = jnp.zeros((m + 1, m), b.dtype)
    cosines, sines = jnp.zeros(m, b.dtype), jnp.zeros(m, b.dtype)
    rhs = jnp.zeros(m + 1, b.dtype).at[0].set(beta)
    rows = jnp.arange(m + 1)

    def keep_going(carry):
        k, _, _, _, _, rhs = carry
        return (k < m) & (jnp.abs(rhs[k]) > tolerance * beta)

    def iterate(carry):
        k, basis, hessenberg, cosines, sines, rhs = carry
        w = apply(basis[k].reshape(shape)).reshape(-1)
        column = jnp.zeros(m + 1, b.dtype)
        for _ in range(2):  # CGS2
            projection = jnp.where(rows <= k, basis @ w, 0.0)
            w = w - projection @ basis
            column = column + projection
        norm = jnp.linalg.norm(w)
        basis = basis.at[k + 1].set(w / jnp.where(norm > 0, norm, 1.0))
        column = column.at[k + 1].set(norm)

        def rotate(j, col):  # the earlier rotations, applied to the new column
            a, c = col[j], col[j + 1]
            return col.at[j].set(cosines[j] * a + sines[j] * c).at[j + 1].set(-sines[j] * a + cosines[j] * c)

        column = jax.lax.fori_loop(0, k, rotate, column)
        r = jnp.hypot(column[k], column[k + 1])
        cos = jnp.where(r > 0, column[k] / jnp.where(r > 0, r, 1.0), 1.0)
        sin = jnp.where(r > 0, column[k + 1] / jnp.where(r > 0, r, 1.0), 0.0)
        column = column.at[k].set(r).at[k + 1].set(0.0)
        rhs = rhs.at[k + 1].set(-sin * rhs[k]).at[k].set(cos * rhs[k])
        return (k + 1, basis, hessenberg.at[:, k].set(column), cosines.at[k].set(cos), sines.at[k].set(sin), rhs)

    k, basis, hessenberg, _, _, rhs = jax.lax.while_loop(
        keep_going, iterate, (jnp.zeros((), jnp.int64), basis, hessenberg, cosines, sines, rhs))
    used = jnp.arange(m) < k
    # the triangular factor padded with the identity beyond the k columns used
    triangle = jnp.where(used[:, None] & used[None, :], hessenberg[:m], jnp.eye(m, dtype=b.dtype))
    y = jax.scipy.linalg.solve_triangular(triangle, jnp.where(used, rhs[:m], 0.0), lower=False)
    x = (y @ basis[:m]).reshape(shape)
    # a singular Hessenberg factor (the operator singular on the Krylov space) gives no solution
    residual = jnp.where(jnp.all(jnp.isfinite(x)), jnp.abs(rhs[k]) / safe_beta, jnp.inf)
    return x, SolverInfo(k, residual)
