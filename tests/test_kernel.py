"""Peskin's kernel (3.6)–(3.8): moment conditions, continuity, derivative."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sibm.kernel import delta_c, phi, phi_prime

R = np.concatenate([np.linspace(0.0, 1.0, 1001), np.random.default_rng(0).uniform(0, 1, 1000)])
SHIFTS = np.arange(-3, 4)


def _shifted(r):
    return r[:, None] - SHIFTS[None, :]


def test_partition_of_unity():
    np.testing.assert_allclose(np.sum(phi(_shifted(R)), axis=1), 1.0, rtol=0, atol=1e-14)


def test_first_moment_zero():
    d = _shifted(R)
    np.testing.assert_allclose(np.sum(d * phi(d), axis=1), 0.0, rtol=0, atol=1e-14)


def test_sum_of_squares_three_eighths():
    np.testing.assert_allclose(np.sum(phi(_shifted(R)) ** 2, axis=1), 3.0 / 8.0, rtol=0, atol=1e-14)


def test_even_parities_sum_to_half():
    # Σ_{j even} φ(r − j) = Σ_{j odd} φ(r − j) = ½, one of Peskin's defining conditions.
    d = _shifted(R)
    even = SHIFTS % 2 == 0
    np.testing.assert_allclose(np.sum(phi(d[:, even]), axis=1), 0.5, atol=1e-14)


def test_support():
    r = np.array([2.0, 2.5, -2.0, 7.0, -3.1])
    assert np.all(np.asarray(phi(r)) == 0.0)
    assert np.all(np.asarray(phi_prime(r)) == 0.0)
    assert np.all(np.asarray(phi(np.array([1.999, -1.999]))) > 0.0)


@pytest.mark.parametrize("r0", [1.0, 2.0, -1.0, -2.0])
def test_continuity_at_breakpoints(r0):
    eps = 1e-9
    for f in (phi, phi_prime):
        below, above = np.asarray(f(np.array([r0 - eps, r0 + eps])))
        assert abs(above - below) < 1e-7, (f.__name__, r0, below, above)


def test_phi_prime_matches_finite_difference():
    r = np.linspace(-2.3, 2.3, 4601)
    r = r[np.min(np.abs(np.abs(r)[:, None] - np.array([0.0, 1.0, 2.0])[None, :]), axis=1) > 1e-3]
    eps = 1e-6
    fd = (np.asarray(phi(r + eps)) - np.asarray(phi(r - eps))) / (2 * eps)
    np.testing.assert_allclose(np.asarray(phi_prime(r)), fd, atol=1e-8)


def test_autodiff_of_phi_is_eq_3_8():
    r = jnp.linspace(-2.5, 2.5, 1001)
    np.testing.assert_allclose(jax.vmap(jax.grad(phi))(r), phi_prime(r), atol=1e-14)


@pytest.mark.parametrize("c_over_h", [1, 2])
def test_delta_c_integrates_to_one_on_the_lattice(c_over_h):
    h = 0.7
    c = c_over_h * h
    rng = np.random.default_rng(1)
    offsets = np.arange(-10, 11) * h
    grid = np.stack(np.meshgrid(offsets, offsets, offsets, indexing="ij"), axis=-1)
    for X in rng.uniform(0, h, size=(5, 3)):
        total = np.sum(np.asarray(delta_c(grid - X, c))) * h**3
        assert abs(total - 1.0) < 1e-13
