"""The fluctuating time-dependent Stokes solver: the exponential integrator (3.52)–(3.54) for û
and the time-integrated velocity Ω̂ (3.57)–(3.60), and the pressure (3.49).

Per Fourier mode and per real coordinate along a divergence-free direction the continuous
equation (3.50) is the Ornstein–Uhlenbeck process du = −u/τ dt + f/ρ dt + √(2ξ) dB, and the
scheme integrates it exactly over a step with the force held constant. The k = 0 mode has
τ₀ = ∞ and ξ₀ = 0; every coefficient below is written as a function of the rate 1/τ_k that
stays finite there and takes its exact limit (û₀ += Δt f̂₀/ρ, no noise).

Thermal noise is drawn as projected real white noise in Fourier space
(:func:`sibm.grid.divergence_free_white_noise`, two scalar draws per mode instead of three):
with it, σ_kĜ_k of (3.53) and c₂Ĝ_k of (3.58) are the same expression on and off 𝒦 (see
``docs/fluid.md``). The Gaussian in the c₂ term is drawn independently of the one in Ξ̂.
"""

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sibm.grid import (
    Grid,
    divergence_free_white_noise,
    gradient_symbol,
    inverse_s2,
    laplacian_rate,
    project_divergence_free,
    transverse_basis,
)


class FluidCoefficients(NamedTuple):
    """Per-mode coefficients of one step, on the half spectrum (a pytree of arrays)."""

    decay: jnp.ndarray  # a_k = exp(−Δt/τ_k), (3.53)
    force_to_velocity: jnp.ndarray  # (1 − a_k) τ_k / ρ, (3.52)
    velocity_to_displacement: jnp.ndarray  # τ_k (1 − a_k), (3.59)
    force_to_displacement: jnp.ndarray  # τ_k (Δt − τ_k(1 − a_k)) / ρ, (3.59)
    noise_velocity: jnp.ndarray  # multiplies Ŵ to give Ξ̂_k = σ_k Ĝ_k, (3.53)–(3.54)
    noise_correlated: jnp.ndarray  # c₁,k of (3.60)
    noise_independent: jnp.ndarray  # multiplies a fresh Ŵ′ to give c₂,k Ĝ′_k, (3.60)
    s: tuple  # s_k = sin(2πk/N), D̂_k = (i/h) s_k, (3.45)
    inv_s2: jnp.ndarray  # 1/|s_k|², 0 on 𝒦
    noise_basis: tuple  # (e₁, e₂, e₃) of :func:`sibm.grid.transverse_basis`


def _one_minus_exp_over(y):
    """(1 − e^{−y})/y, equal to 1 at y = 0."""
    small = y < 1e-8
    y_safe = np.where(small, 1.0, y)
    return np.where(small, 1.0 - y / 2.0, -np.expm1(-y_safe) / y_safe)


def _exp_remainder_over_square(y):
    """(y − 1 + e^{−y})/y², equal to ½ at y = 0 (Taylor series below y = 0.01)."""
    small = y < 1e-2
    y_safe = np.where(small, 1.0, y)
    series = 0.5 - y / 6 + y**2 / 24 - y**3 / 120 + y**4 / 720 - y**5 / 5040
    return np.where(small, series, (y_safe + np.expm1(-y_safe)) / y_safe**2)


def _tanh_over(x):
    """tanh(x)/x, equal to 1 at x = 0."""
    small = x < 1e-8
    x_safe = np.where(small, 1.0, x)
    return np.where(small, 1.0 - x**2 / 3.0, np.tanh(x_safe) / x_safe)


def _tanh_defect_over_square(x):
    """(x − tanh x)/x², equal to 0 at x = 0 (Taylor series below x = 0.1)."""
    small = x < 0.1
    x_safe = np.where(small, 1.0, x)
    series = (
        x / 3
        - 2 * x**3 / 15
        + 17 * x**5 / 315
        - 62 * x**7 / 2835
        + 1382 * x**9 / 155925
        - 21844 * x**11 / 6081075
    )
    return np.where(small, series, (x_safe - np.tanh(x_safe)) / x_safe**2)


def fluid_coefficients(grid: Grid, rho: float, mu: float, kT: float, dt: float) -> FluidCoefficients:
    """The coefficients of (3.52)–(3.60) for every stored mode.

    ``kT`` = k_B T sets the noise; pass 0 for a deterministic fluid.
    """
    for name, value in (("rho", rho), ("mu", mu), ("dt", dt)):
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name} = {value!r}: must be positive")
    if not np.isfinite(kT) or kT < 0:
        raise ValueError(f"kT = {kT!r}: must be non-negative")
    rate = laplacian_rate(grid, mu / rho)  # 1/τ_k
    y = rate * dt  # Δt/τ_k
    decay = np.exp(-y)
    tau_one_minus_a = dt * _one_minus_exp_over(y)  # τ(1 − a)
    tau_dt_remainder = dt**2 * _exp_remainder_over_square(y)  # τ(Δt − τ(1 − a))
    x = y / 2.0
    c1 = dt / 2.0 * _tanh_over(x)  # τ tanh(Δt/2τ)
    two_tau_dt_minus_2c1 = dt**2 * _tanh_defect_over_square(x)  # 2τ(Δt − 2c₁)
    amplitude = np.sqrt(kT / (rho * grid.volume))
    # σ_k Ĝ_k = √(kT/ρL³) √(1 − a²) Ŵ and c₂ Ĝ′ = √(kT/ρL³) √(2τ(Δt − 2c₁)) Ŵ′, on and off 𝒦.
    noise_velocity = amplitude * np.sqrt(-np.expm1(-2.0 * y))
    noise_independent = amplitude * np.sqrt(two_tau_dt_minus_2c1)
    s = tuple(jnp.asarray(v) for v in gradient_symbol(grid))
    as_array = jnp.asarray
    return FluidCoefficients(
        decay=as_array(decay),
        force_to_velocity=as_array(tau_one_minus_a / rho),
        velocity_to_displacement=as_array(tau_one_minus_a),
        force_to_displacement=as_array(tau_dt_remainder / rho),
        noise_velocity=as_array(noise_velocity),
        noise_correlated=as_array(c1),
        noise_independent=as_array(noise_independent),
        s=s,
        inv_s2=as_array(inverse_s2(grid)),
        noise_basis=tuple(as_array(e) for e in transverse_basis(grid)),
    )


def draw_noise(coeffs: FluidCoefficients, key, grid: Grid):
    """The two independent divergence-free white noises (Ŵ, Ŵ′) of one step."""
    key_xi, key_independent = jax.random.split(key)
    return (
        divergence_free_white_noise(key_xi, grid, coeffs.noise_basis),
        divergence_free_white_noise(key_independent, grid, coeffs.noise_basis),
    )


@partial(jax.jit, static_argnames=("grid",))
def equilibrium_velocity(coeffs: FluidCoefficients, key, grid: Grid, rho: float, kT: float):
    """A draw of û from the stationary law of (3.50) with no force: divergence-free, Gaussian,
    ⟨|û_k|²⟩ = 2k_BT/(ρL³) off 𝒦 and 3k_BT/(ρL³) on 𝒦 (4.6), and û₀ = 0. Starting here skips
    the equilibration of the fluid."""
    w = divergence_free_white_noise(key, grid, coeffs.noise_basis)
    return (jnp.sqrt(kT / (rho * grid.volume)) * w).at[:, 0, 0, 0].set(0.0)


def fluid_step(coeffs: FluidCoefficients, u_hat, f_hat, noise=None):
    """One step of (3.52) and the integrated velocity (3.58)–(3.59).

    ``u_hat`` is divergence-free, ``f_hat`` the Fourier transform of the (non-thermal) force density
    held constant over the step, ``noise`` the pair (Ŵ, Ŵ′) of :func:`draw_noise` (already
    projected) or ``None`` for a deterministic step. Returns (û^{n+1}, Ω̂^n).
    """
    c = coeffs
    du, omega = force_response(c, f_hat)
    u_next = c.decay * u_hat + du
    omega = c.velocity_to_displacement * u_hat + omega
    if noise is not None:
        w, w_independent = noise
        xi = c.noise_velocity * w  # P⊥ Ξ̂ⁿ
        u_next = u_next + xi
        omega = omega + c.noise_correlated * xi + c.noise_independent * w_independent
    return u_next, omega


def force_response(coeffs: FluidCoefficients, f_hat):
    """The part of (û^{n+1}, Ω̂ⁿ) of :func:`fluid_step` that a force density ``f_hat`` held over the
    step makes, linear in it: ((1 − a)τ/ρ P⊥f̂, τ(Δt − τ(1 − a))/ρ P⊥f̂) of (3.52), (3.59)."""
    f_projected = project_divergence_free(f_hat, coeffs.s, coeffs.inv_s2)
    return coeffs.force_to_velocity * f_projected, coeffs.force_to_displacement * f_projected


def pressure_hat(coeffs: FluidCoefficients, f_hat, h: float):
    """p̂_k = −D̂_k·f̂_k/‖D̂_k‖² = −i h (s_k·f̂_k)/|s_k|², 0 on 𝒦, eq. (3.49)."""
    s1, s2, s3 = coeffs.s
    return -1j * h * (s1 * f_hat[0] + s2 * f_hat[1] + s3 * f_hat[2]) * coeffs.inv_s2
