"""Peskin's four-point immersed-boundary kernel, eqs. (3.6)–(3.8)."""

import jax.numpy as jnp


def phi(r):
    """The one-dimensional kernel φ(r) of eq. (3.7), support |r| < 2.

    Each branch is evaluated at a safe argument where it is not selected, so automatic
    differentiation of φ is exact everywhere and gives eq. (3.8).
    """
    a = jnp.abs(r)
    inner = a <= 1.0
    outer = (a > 1.0) & (a < 2.0)
    a_in = jnp.where(inner, a, 0.5)
    a_out = jnp.where(outer, a, 1.5)
    phi_in = (3.0 - 2.0 * a_in + jnp.sqrt(1.0 + 4.0 * a_in - 4.0 * a_in**2)) / 8.0
    phi_out = (5.0 - 2.0 * a_out - jnp.sqrt(-7.0 + 12.0 * a_out - 4.0 * a_out**2)) / 8.0
    return jnp.where(inner, phi_in, jnp.where(outer, phi_out, 0.0))


def phi_prime(r):
    """The derivative φ′(r) of eq. (3.8), written out as the paper gives it."""
    a = jnp.abs(r)
    inner = a <= 1.0
    outer = (a > 1.0) & (a < 2.0)
    a_in = jnp.where(inner, a, 0.5)
    a_out = jnp.where(outer, a, 1.5)
    d_in = -1.0 + (1.0 - 2.0 * a_in) / jnp.sqrt(1.0 + 4.0 * a_in - 4.0 * a_in**2)
    d_out = -1.0 - (3.0 - 2.0 * a_out) / jnp.sqrt(-7.0 + 12.0 * a_out - 4.0 * a_out**2)
    return jnp.sign(r) / 4.0 * jnp.where(inner, d_in, jnp.where(outer, d_out, 0.0))


def delta_c(r, c):
    """The three-dimensional kernel δ_c(r) = c⁻³ φ(r₁/c) φ(r₂/c) φ(r₃/c), eq. (3.6).

    ``r`` has shape (..., 3); ``c`` is the kernel width parameter (support 4c per direction).
    """
    return jnp.prod(phi(jnp.asarray(r) / c), axis=-1) / c**3
