"""The equilibrium area of a thermal triangulated membrane: ⟨σA⟩ = (3/2)(N_v − 1) k_BT exactly."""

import jax
import jax.numpy as jnp
import numpy as np

from sibm.fluid import fluid_coefficients
from sibm.grid import Grid
from sibm.integrator import Model, Setup, initial_state, simulate
from sibm.membrane import reference_geometry
from sibm.mesh import icosphere, total_area
from sibm.model import System, SystemParams
from sibm.statistics import mean_stderr
from sibm.theory import membrane_mean_area
from sibm.units import BOLTZMANN, DENSITY, TEMPERATURE, VISCOSITY

KT = BOLTZMANN * TEMPERATURE


def test_tension_membrane_samples_the_exact_mean_area():
    """A 42-vertex membrane with tension only (2.5) in the fluctuating fluid, slip γ = 1e6, Δt = 1 ns.

    Under σA alone the continuum picture (no solutes, no pressure) would let it shrink to nothing;
    the discrete membrane's N_v − 1 degrees of freedom of scale hold ⟨σA⟩ at (3/2)(N_v − 1)k_BT =
    61.5 k_BT whatever shapes it visits (its triangles fold freely here, which does not matter).
    σ is chosen so that this is the area of a sphere of 35 nm. The slowest relaxation, of the
    area, takes τ ≈ N_vγ/(8πσ) ≈ 160 ns; 20 µs are recorded and the first 4 µs dropped.
    """
    grid = Grid(16, 125.0)
    V, mesh = icosphere(1)
    n = len(V)
    sigma = 1.5 * (n - 1) * KT / (4 * np.pi * 35.0**2)
    X = grid.L / 2 + 35.0 * V
    system = System(n_membrane=n, n_solutes=0, kernel_width=grid.h, L=grid.L)
    params = SystemParams(mesh=mesh, reference=reference_geometry(jnp.asarray(X), mesh),
                          kappa_b=0.0, kappa_s=0.0, sigma=sigma)
    setup = Setup(grid=grid, dt=1.0, kT=KT, kernel_width=grid.h, force=system)
    model = Model(fluid_coefficients(grid, DENSITY, VISCOSITY, KT, 1.0), jnp.full(n, 1 / 1e6), params)
    _, areas, _ = simulate(setup, model, initial_state(grid, jnp.asarray(X)), jax.random.key(0), 2000, 10,
                           lambda s: total_area(s.X, mesh))
    areas = np.asarray(areas)
    assert np.all(np.isfinite(areas))
    est = mean_stderr(sigma * areas[400:] / KT)
    expected = sigma * membrane_mean_area(n, KT, sigma) / KT
    assert abs(expected - 61.5) < 1e-9
    assert est.stderr < 0.02 * expected
    assert abs(est.mean - expected) < 3 * est.stderr, (est.mean, est.stderr)


def test_discrete_radius_reduces_to_4_19_and_to_the_mean_area():
    from sibm.theory import discrete_equilibrium_radius, equilibrium_radius

    sigma = 3088.2
    assert abs(discrete_equilibrium_radius(100, 1, KT, sigma) - equilibrium_radius(100, KT, sigma)) < 1e-12
    R = discrete_equilibrium_radius(0, 642, KT, sigma)
    assert abs(4 * np.pi * R**2 / membrane_mean_area(642, KT, sigma) - 1) < 1e-12
    assert abs(discrete_equilibrium_radius(100, 642, KT, sigma) - 272.2112) < 1e-3  # docs/theory.md
