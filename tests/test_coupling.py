"""Spreading Λ (3.27), interpolation Γ (3.28)–(3.29) and the drift field (3.32)."""

import numpy as np
import pytest

from sibm.coupling import drift_field, interpolate, make_stencil, spread, stencil_width
from sibm.grid import Grid
from sibm.kernel import delta_c

GRID = Grid(16, 40.0)


def _points(rng, M=50):
    # anywhere, including outside [0, L) and right at the periodic boundary
    X = rng.uniform(-GRID.L, 2 * GRID.L, size=(M, 3))
    X[:5] = [[0, 0, 0], [GRID.L, 0, 0], [GRID.L - 1e-12, GRID.h / 2, 0], [-1e-9, 0, GRID.L], [GRID.h, 2 * GRID.h, -GRID.h]]
    return X


@pytest.mark.parametrize("c_over_h", [1.0, 1.5, 2.0])
def test_spread_and_interpolate_are_adjoint(c_over_h):
    rng = np.random.default_rng(2)
    X = _points(rng)
    F = rng.normal(size=X.shape)
    u = rng.normal(size=(3,) + GRID.physical_shape)
    st = make_stencil(X, GRID, c_over_h * GRID.h)
    lagrangian = np.sum(np.asarray(interpolate(st, u, GRID)) * F)
    eulerian = np.sum(u * np.asarray(spread(st, F, GRID))) * GRID.h**3
    assert abs(lagrangian - eulerian) <= 1e-12 * abs(eulerian)


def test_spread_matches_direct_kernel_sum_with_periodic_images():
    rng = np.random.default_rng(3)
    X = _points(rng, M=7)
    F = rng.normal(size=X.shape)
    f = np.asarray(spread(make_stencil(X, GRID, GRID.h), F, GRID))
    m = np.arange(GRID.N) * GRID.h
    x = np.stack(np.meshgrid(m, m, m, indexing="ij"), axis=-1)
    direct = np.zeros_like(f)
    for Xk, Fk in zip(X, F):
        d = x - Xk
        d -= GRID.L * np.round(d / GRID.L)  # nearest image: support 4h ≪ L
        direct += Fk[:, None, None, None] * np.asarray(delta_c(d, GRID.h))[None]
    np.testing.assert_allclose(f, direct, atol=1e-14 * np.abs(direct).max())


def test_spread_conserves_total_force():
    rng = np.random.default_rng(4)
    X = _points(rng)
    F = rng.normal(size=X.shape)
    f = np.asarray(spread(make_stencil(X, GRID, GRID.h), F, GRID))
    np.testing.assert_allclose(f.sum(axis=(1, 2, 3)) * GRID.h**3, F.sum(axis=0), atol=1e-12)


def test_interpolation_is_exact_for_constant_fields():
    X = _points(np.random.default_rng(5))
    u = np.ones((3,) + GRID.physical_shape) * np.array([1.0, -2.0, 3.0])[:, None, None, None]
    U = np.asarray(interpolate(make_stencil(X, GRID, GRID.h), u, GRID))
    np.testing.assert_allclose(U, np.broadcast_to([1.0, -2.0, 3.0], U.shape), atol=1e-13)


def test_stencil_width():
    assert stencil_width(GRID, GRID.h) == 4
    assert stencil_width(GRID, 2 * GRID.h) == 8
    assert stencil_width(GRID, 1.5 * GRID.h) == 6


@pytest.mark.parametrize("c_over_h", [1.0, 2.0])
def test_drift_field_is_finite_difference_of_spread_kernel(c_over_h):
    """k_BT (∇_X·Λ)_m,β = k_BT Σ_k ∂δ_c(x_m − X_k)/∂X_kβ, by central differences in X."""
    rng = np.random.default_rng(6)
    # general positions (φ′ has kinks at |r| = 1, 2, where a difference quotient is only O(ε)),
    # one of them straddling the periodic boundary
    X = rng.uniform(-GRID.L, 2 * GRID.L, size=(20, 3))
    X[0] = [GRID.L - 0.3 * GRID.h, 0.2 * GRID.h, -0.4 * GRID.h]
    kT, c, eps = 2.5, c_over_h * GRID.h, 1e-6 * GRID.h
    drift = np.asarray(drift_field(make_stencil(X, GRID, c), GRID, kT))
    fd = np.zeros_like(drift)
    for beta in range(3):
        e = np.zeros(3)
        e[beta] = 1.0
        unit = np.tile(e, (len(X), 1))
        plus = np.asarray(spread(make_stencil(X + eps * e, GRID, c), unit, GRID))[beta]
        minus = np.asarray(spread(make_stencil(X - eps * e, GRID, c), unit, GRID))[beta]
        fd[beta] = kT * (plus - minus) / (2 * eps)
    scale = np.abs(drift).max()
    np.testing.assert_allclose(drift, fd, atol=1e-7 * scale)
    # The drift integrates to zero: Σ_m ∂_X δ_c h³ = ∂_X 1 = 0.
    np.testing.assert_allclose(drift.sum(axis=(1, 2, 3)) * GRID.h**3, 0.0, atol=1e-12 * scale * GRID.L**3)
