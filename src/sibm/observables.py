"""Observables: fluid temperature (4.5) and modal temperatures (4.7); wall pressure (4.9)–(4.10);
enclosed volume and centroid (4.21) of the membrane (the effective radius (4.15) is
:func:`sibm.theory.sphere_radius`); the pressure (3.49) and its jump (4.23).

Temperature dof count. Eq. (4.3) counts 2(N³ − 8) + 3·8 = 2(N³ + 4) velocity degrees of freedom,
including the three of the k = 0 mode. That mode has τ₀ = ∞ and ξ₀ = 0: the noise never drives
it and internal forces sum to zero, so it stays at rest and carries no kinetic energy. The
thermalized count is 2(N³ − 8) + 3·7 = 2N³ + 5, and :func:`temperature` divides by (N³ + 5/2) k_B
instead of (N³ + 4) k_B. The relative difference, 1.5/(N³ + 4), is 6e-6 at N = 64 but 0.3% at N = 8,
where the paper's count would bias the test of ⟨T⟩ = T.
"""

import jax
import jax.numpy as jnp
import numpy as np

from sibm.coupling import interpolate, make_stencil
from sibm.fluid import pressure_hat
from sibm.grid import Grid, half_spectrum_weights, in_K, to_physical, to_spectral
from sibm.mesh import Mesh, enclosed_volume
from sibm.solutes import well_energy
from sibm.units import BOLTZMANN


def kinetic_energy(u_hat, grid: Grid, rho: float):
    """(ρ/2) Σ_m |u_m|² h³ of eq. (4.2), evaluated by Parseval as (ρ/2) L³ Σ_k |û_k|²."""
    weights = jnp.asarray(half_spectrum_weights(grid))
    return 0.5 * rho * grid.volume * jnp.sum(weights * jnp.sum(jnp.abs(u_hat) ** 2, axis=0))


def temperature(u_hat, grid: Grid, rho: float, k_B: float = BOLTZMANN):
    """Instantaneous fluid temperature of eq. (4.5), with the thermalized dof count N³ + 5/2
    in place of N³ + 4 (see the module docstring)."""
    return kinetic_energy(u_hat, grid, rho) / ((grid.N**3 + 2.5) * k_B)


def modal_dof(grid: Grid) -> np.ndarray:
    """Degrees of freedom of each mode in (4.6): 3 on 𝒦, 2 off 𝒦."""
    return np.where(in_K(grid), 3.0, 2.0)


def modal_temperature(u_hat, grid: Grid, rho: float, k_B: float = BOLTZMANN):
    """ρ L³ |û_k|² / (d_k k_B) for every stored mode, eq. (4.7) before the time average
    (d_k = 3 on 𝒦, 2 off). Average it over time to get T_k. The k = 0 entry is always 0."""
    dof = jnp.asarray(modal_dof(grid))
    return rho * grid.volume * jnp.sum(jnp.abs(u_hat) ** 2, axis=0) / (dof * k_B)


def wall_pressure(X_solutes, center, R, strength, c):
    """p_wall = (4πR²)⁻¹ Σ_k −F^{(k)}·n̂^{(k)}, eqs. (4.9)–(4.10), with F^{(k)} the force of the
    well (4.8) on solute k and n̂^{(k)} its unit radial vector from the well's center."""
    F = -jax.grad(well_energy)(X_solutes, center, R, strength, c)
    rel = X_solutes - center
    n = rel / jnp.linalg.norm(rel, axis=-1, keepdims=True)
    return jnp.sum(-F * n) / (4.0 * jnp.pi * R**2)


def membrane_volume(X_membrane, mesh: Mesh):
    """Volume enclosed by the triangulated membrane (divergence theorem)."""
    return enclosed_volume(X_membrane, mesh)


def centroid(X_membrane):
    """X_in = N_v⁻¹ Σ_ℓ X_memb^{(ℓ)}, eq. (4.21)."""
    return jnp.mean(X_membrane, axis=0)


def pressure_field(stepper, state):
    """The pressure p_m of (3.49) from the deterministic force density fⁿ of ``stepper``
    (:class:`sibm.integrator.ExplicitStepper`) at ``state``, shape (N, N, N)."""
    grid = stepper.fluid.grid
    f, _, _ = stepper.force_density(state.X, state.step * stepper.dt)
    p_hat = pressure_hat(stepper.coefficients, to_spectral(f, grid), grid.h)
    return to_physical(p_hat[None], grid)[0]


def pressure_jump(pressure, X_in, grid: Grid, c):
    """[p] = Γp(X_in) − Γp(X_out), X_out = X_in + (L/2)(e₁ + e₂ + e₃), eqs. (4.22)–(4.23);
    ``pressure`` is the physical field (N, N, N)."""
    points = jnp.stack([X_in, X_in + grid.L / 2.0])
    p = interpolate(make_stencil(points, grid, c), pressure[None], grid)[:, 0]
    return p[0] - p[1]
