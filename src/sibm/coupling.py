"""Eulerian–Lagrangian coupling: spreading Λ (3.27), interpolation Γ (3.28)–(3.29) and the
thermal drift field k_BT ∇_X·Λ (3.32), for any number of points anywhere in the periodic box.

Each point touches a cube of ``w = ceil(4c/h)`` grid points per direction (w = 4 for c = h).
The kernel factorizes, δ_c(x_m − X) = Π_α φ((x_{m,α} − X_α)/c)/c, so the per-direction weights
are computed once per point and combined by outer products.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from sibm.grid import Grid
from sibm.kernel import phi, phi_prime


class Stencil(NamedTuple):
    """Where and how strongly each of M points couples to the grid."""

    flat_index: jnp.ndarray  # (M, w, w, w) index into the flattened N³ grid
    weight: jnp.ndarray  # (M, 3, w) φ(r)/c per direction, r = (x_m − X)/c
    weight_derivative: jnp.ndarray  # (M, 3, w) ∂/∂x_m of φ((x_m − X)/c)/c = φ′(r)/c²


def stencil_width(grid: Grid, c: float) -> int:
    """Grid points per direction inside the open support |x_m − X| < 2c."""
    return math.ceil(4.0 * c / grid.h - 1e-9)


def make_stencil(X, grid: Grid, c: float) -> Stencil:
    """The stencil of points ``X`` of shape (M, 3), with kernel width ``c`` (default choice c = h)."""
    width = stencil_width(grid, c)
    h, N = grid.h, grid.N
    start = jnp.floor(X / h - 2.0 * c / h).astype(jnp.int32) + 1  # (M, 3)
    index = start[:, :, None] + jnp.arange(width)  # (M, 3, w) unwrapped grid indices
    r = (index * h - X[:, :, None]) / c
    weight = phi(r) / c
    weight_derivative = phi_prime(r) / c**2
    wrapped = index % N
    flat = (
        wrapped[:, 0, :, None, None] * (N * N)
        + wrapped[:, 1, None, :, None] * N
        + wrapped[:, 2, None, None, :]
    )
    return Stencil(flat, weight, weight_derivative)


def _outer3(a, b, c):
    """(M, w) × (M, w) × (M, w) → (M, w, w, w)."""
    return a[:, :, None, None] * b[:, None, :, None] * c[:, None, None, :]


def kernel_values(stencil: Stencil):
    """δ_c(x_m − X) on each point's stencil, shape (M, w, w, w)."""
    w = stencil.weight
    return _outer3(w[:, 0], w[:, 1], w[:, 2])


def _scatter(stencil: Stencil, values, grid: Grid):
    """Σ over points of per-point stencil values (M, w, w, w, 3) → field (3, N, N, N).

    One scatter-add into the component-first layout, so the N³ field is never transposed."""
    components = jnp.moveaxis(values, -1, 0).reshape(3, -1)
    field = jnp.zeros((3, grid.N**3), dtype=values.dtype)
    return field.at[:, stencil.flat_index.reshape(-1)].add(components).reshape((3,) + grid.physical_shape)


def spread_values(stencil: Stencil, forces, kT):
    """Per-point stencil values of Λ F + k_BT ∇_X·Λ, shape (M, w, w, w, 3)."""
    w, d = stencil.weight, stencil.weight_derivative
    values = kernel_values(stencil)[..., None] * forces[:, None, None, None, :]
    if kT is not None:
        # ∂δ_c(x_m − X)/∂X_α = −(∂_α δ_c)(x_m − X): the drift is −k_BT Σ_k (∂_α δ_c)(x_m − X_k).
        gradient = jnp.stack(
            [_outer3(d[:, 0], w[:, 1], w[:, 2]), _outer3(w[:, 0], d[:, 1], w[:, 2]), _outer3(w[:, 0], w[:, 1], d[:, 2])],
            axis=-1,
        )
        values = values - kT * gradient
    return values


def spread(stencil: Stencil, forces, grid: Grid, kT=None):
    """Force density f_m = Σ_k F^{(k)} δ_c(x_m − X^{(k)}) of eq. (3.27), plus the drift field
    k_BT (∇_X·Λ)_m of eq. (3.32) when ``kT`` is given. Returns shape (3, N, N, N)."""
    return _scatter(stencil, spread_values(stencil, forces, kT), grid)


def drift_field(stencil: Stencil, grid: Grid, kT):
    """k_BT (∇_X·Λ)_m of eq. (3.32) alone, shape (3, N, N, N)."""
    M = stencil.flat_index.shape[0]
    return spread(stencil, jnp.zeros((M, 3)), grid, kT)


def interpolate(stencil: Stencil, field, grid: Grid):
    """U^{(k)} = Σ_m u_m δ_c(x_m − X^{(k)}) h³ of eqs. (3.28)–(3.29); ``field`` (C, N, N, N) → (M, C)
    (C = 3 for a velocity, 1 for the pressure of (4.23))."""
    gathered = field.reshape(field.shape[0], -1)[:, stencil.flat_index]  # (C, M, w, w, w)
    return jnp.einsum("mijk,cmijk->mc", kernel_values(stencil), gathered) * grid.h**3
